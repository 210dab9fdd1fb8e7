#include "anim/simd_path.h"

#include <atomic>
#include <cstdlib>
#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>
#endif

#include "anim/simd.h"

namespace posecast::anim {

namespace {

bool cpu_has_avx2_fma_f16c() {
#if defined(POSECAST_HAVE_SSE) && (defined(__GNUC__) || defined(__clang__))
  __builtin_cpu_init();  // may run before the constructors that would call it
  // clang 14's __builtin_cpu_supports has no "f16c": CPUID leaf 1 for it.
  unsigned eax = 0, ebx = 0, ecx = 0, edx = 0;
  const bool f16c = __get_cpuid(1, &eax, &ebx, &ecx, &edx) && (ecx & bit_F16C) != 0;
  return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && f16c;
#else
  return false;
#endif
}

SimdPath initial_path() {
  if (const char* env = std::getenv("POSECAST_SIMD")) {
    if (const auto p = parse_simd_path(env); p && simd_path_supported(*p)) return *p;
  }
  return best_simd_path();
}

// Function-local so that jobs run from other static initialisers see it set.
std::atomic<SimdPath>& current_path() {
  static std::atomic<SimdPath> path{initial_path()};
  return path;
}

}  // namespace

bool simd_path_supported(SimdPath path) {
  switch (path) {
    case SimdPath::kReference: return !simd::kUsesSse;
    case SimdPath::kSse2: return simd::kUsesSse;
    case SimdPath::kAvx2: {
      static const bool has = simd::kUsesSse && cpu_has_avx2_fma_f16c();
      return has;
    }
  }
  return false;
}

SimdPath best_simd_path() {
  if (simd_path_supported(SimdPath::kAvx2)) return SimdPath::kAvx2;
  return simd::kUsesSse ? SimdPath::kSse2 : SimdPath::kReference;
}

SimdPath simd_path() { return current_path().load(std::memory_order_relaxed); }

bool set_simd_path(SimdPath path) {
  if (!simd_path_supported(path)) return false;
  current_path().store(path, std::memory_order_relaxed);
  return true;
}

std::optional<SimdPath> parse_simd_path(std::string_view name) {
  if (name == "sse2") return SimdPath::kSse2;
  if (name == "avx2") return SimdPath::kAvx2;
  if (name == "ref") return SimdPath::kReference;
  if (name == "auto") return best_simd_path();
  return std::nullopt;
}

const char* to_string(SimdPath path) {
  switch (path) {
    case SimdPath::kReference: return "ref";
    case SimdPath::kSse2: return "sse2";
    case SimdPath::kAvx2: return "avx2";
  }
  return "?";
}

}  // namespace posecast::anim
