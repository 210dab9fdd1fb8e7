// Fuzzes glTF import from memory (GLB and JSON .gltf), as the server meets an
// avatar file: tinygltf's parse and then our validation of every accessor,
// sampler and node. Textures go through import's no-op image loader.
#include <cstddef>
#include <cstdint>
#include <span>

#include "anim/gltf_import.h"

// External buffer URIs resolve against this folder, which does not exist: a
// fuzzed `uri` (relative, absolute or with `..`) then finds no file, so a run
// never reads the machine's files (or blocks on a FIFO or /dev/zero), and
// only bytes in the input reach the importer.
static constexpr const char* kNoBaseDir = "/nonexistent-posecast-fuzz";

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, std::size_t size) {
  (void)posecast::anim::import_gltf_memory(std::span<const uint8_t>(data, size), "fuzz.gltf", kNoBaseDir);
  return 0;
}
