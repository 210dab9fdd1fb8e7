// png.mjs: decodes the PNGs Chromium's screenshots are (8-bit RGB or RGBA, not interlaced)
// into RGBA pixels, with node's zlib and nothing else. Errors are values: {error}.
import { inflateSync } from 'node:zlib';

const SIGNATURE = Buffer.from([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]);

/** bytes (Buffer) -> {width, height, rgba: Uint8Array(width·height·4)} | {error}. */
export function decodePng(bytes) {
  if (bytes.length < 8 || !bytes.subarray(0, 8).equals(SIGNATURE)) return { error: 'not a PNG' };
  let width = 0, height = 0, colorType = -1;
  const idat = [];
  for (let o = 8; o + 8 <= bytes.length;) {
    const len = bytes.readUInt32BE(o), type = bytes.toString('latin1', o + 4, o + 8);
    if (o + 12 + len > bytes.length) return { error: `chunk ${type} runs past the end` };
    const data = bytes.subarray(o + 8, o + 8 + len);
    if (type === 'IHDR') {
      width = data.readUInt32BE(0); height = data.readUInt32BE(4);
      const depth = data[8]; colorType = data[9];
      if (depth !== 8 || (colorType !== 2 && colorType !== 6) || data[12] !== 0) {
        return { error: `unsupported PNG: depth ${depth}, colour type ${colorType}, interlace ${data[12]}` };
      }
    } else if (type === 'IDAT') idat.push(data);
    else if (type === 'IEND') break;
    o += 12 + len;
  }
  if (colorType < 0 || width === 0 || height === 0) return { error: 'no IHDR' };
  let raw;
  try { raw = inflateSync(Buffer.concat(idat)); } catch (e) { return { error: `IDAT: ${e.message}` }; }
  const bpp = colorType === 6 ? 4 : 3, stride = width * bpp;
  if (raw.length !== height * (stride + 1)) return { error: `IDAT holds ${raw.length} bytes, expected ${height * (stride + 1)}` };
  const cur = new Uint8Array(stride), prev = new Uint8Array(stride);
  const rgba = new Uint8Array(width * height * 4);
  for (let y = 0; y < height; y++) {
    const filter = raw[y * (stride + 1)], line = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let i = 0; i < stride; i++) {
      const a = i >= bpp ? cur[i - bpp] : 0, b = prev[i], c = i >= bpp ? prev[i - bpp] : 0;
      let p;
      switch (filter) {
        case 0: p = 0; break;
        case 1: p = a; break;
        case 2: p = b; break;
        case 3: p = (a + b) >> 1; break;
        case 4: { // Paeth
          const pa = Math.abs(b - c), pb = Math.abs(a - c), pc = Math.abs(a + b - 2 * c);
          p = pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
          break;
        }
        default: return { error: `row ${y}: filter ${filter}` };
      }
      cur[i] = (line[i] + p) & 255;
    }
    for (let x = 0; x < width; x++) {
      const o = (y * width + x) * 4;
      rgba[o] = cur[x * bpp]; rgba[o + 1] = cur[x * bpp + 1]; rgba[o + 2] = cur[x * bpp + 2];
      rgba[o + 3] = bpp === 4 ? cur[x * bpp + 3] : 255;
    }
    prev.set(cur);
  }
  return { width, height, rgba };
}
