#pragma once
// Runs a test body once per SIMD path the jobs can take (issue 14): the
// reference path in a POSECAST_SIMD_REF build, SSE2 and AVX2 otherwise. A
// path this CPU or build lacks is reported as skipped, not passed.
#include <string>

#include <gtest/gtest.h>

#include "anim/simd_path.h"

namespace posecast::test {

inline constexpr anim::SimdPath kAllSimdPaths[] = {anim::SimdPath::kReference, anim::SimdPath::kSse2,
                                                   anim::SimdPath::kAvx2};

inline std::string simd_path_name(const testing::TestParamInfo<anim::SimdPath>& info) {
  return anim::to_string(info.param);
}

}  // namespace posecast::test

// In a TEST_P over kAllSimdPaths: force GetParam() or skip the test.
#define POSECAST_FORCE_SIMD_PATH_OR_SKIP()                                                         \
  ::posecast::anim::ScopedSimdPath simd_path_scope_(GetParam());                                   \
  if (!simd_path_scope_.ok()) GTEST_SKIP() << ::posecast::anim::to_string(GetParam()) << " not supported here"
