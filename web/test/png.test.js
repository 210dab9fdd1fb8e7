// node --test web/test/
// The browser test's PNG decoder (web/browser-test/png.mjs) on images written here from the
// PNG specification: every row filter, RGB and RGBA, and the refusals.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { deflateSync } from 'node:zlib';
import { decodePng } from '../browser-test/png.mjs';

function chunk(type, data) {
  const out = Buffer.alloc(12 + data.length);
  out.writeUInt32BE(data.length, 0);
  out.write(type, 4, 'latin1');
  data.copy(out, 8);
  // The CRC is not checked by the decoder (Chromium's are right); leave it zero.
  return out;
}

/** rows: arrays of channel bytes; filters: one filter type per row, applied as the spec says. */
function encodePng(width, rows, filters, colorType) {
  const bpp = colorType === 6 ? 4 : 3;
  const raw = [];
  rows.forEach((row, y) => {
    const prev = y > 0 ? rows[y - 1] : new Array(row.length).fill(0);
    raw.push(filters[y]);
    row.forEach((x, i) => {
      const a = i >= bpp ? row[i - bpp] : 0, b = prev[i], c = i >= bpp ? prev[i - bpp] : 0;
      const pa = Math.abs(b - c), pb = Math.abs(a - c), pc = Math.abs(a + b - 2 * c);
      const paeth = pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
      const predictor = [0, a, b, Math.floor((a + b) / 2), paeth][filters[y]];
      raw.push((x - predictor + 256) & 255);
    });
  });
  const ihdr = Buffer.alloc(13);
  ihdr.writeUInt32BE(width, 0); ihdr.writeUInt32BE(rows.length, 4);
  ihdr[8] = 8; ihdr[9] = colorType;
  return Buffer.concat([Buffer.from([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]), chunk('IHDR', ihdr),
    chunk('IDAT', deflateSync(Buffer.from(raw))), chunk('IEND', Buffer.alloc(0))]);
}

test('decodePng: every filter type, RGBA', () => {
  const rows = [];
  for (let y = 0; y < 5; y++) rows.push([...Array(3 * 4)].map((_, i) => (y * 53 + i * 31 + ((i * y) % 7) * 17) & 255));
  const img = decodePng(encodePng(3, rows, [0, 1, 2, 3, 4], 6));
  assert.equal(img.error, undefined);
  assert.equal(img.width, 3); assert.equal(img.height, 5);
  assert.deepEqual(Array.from(img.rgba), rows.flat());
});

test('decodePng: RGB gets alpha 255', () => {
  const rows = [[10, 20, 30, 200, 100, 0], [0, 0, 0, 255, 255, 255]];
  const img = decodePng(encodePng(2, rows, [4, 3], 2));
  assert.deepEqual(Array.from(img.rgba), [10, 20, 30, 255, 200, 100, 0, 255, 0, 0, 0, 255, 255, 255, 255, 255]);
});

test('decodePng: refuses what is not an 8-bit RGB(A) PNG, as error values', () => {
  assert.equal(decodePng(Buffer.from('GIF89a')).error, 'not a PNG');
  const png = encodePng(1, [[1, 2, 3]], [0], 2);
  const gray = Buffer.from(png); gray[8 + 8 + 9] = 0; // IHDR colour type 0
  assert.match(decodePng(gray).error, /unsupported PNG/);
  const badFilter = encodePng(1, [[1, 2, 3]], [5], 2);
  assert.match(decodePng(badFilter).error, /filter 5/);
  assert.match(decodePng(png.subarray(0, png.length - 20)).error, /past the end|IDAT/);
});
