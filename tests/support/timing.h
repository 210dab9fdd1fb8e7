#pragma once
// Whether this build judges timing. ASan and TSan run the server several
// times slower, so a tick can be late there for the instrumentation alone:
// tests that assert no late tick or an exact cadence do so only in plain
// builds, and check everything else in every build.
namespace posecast::test {

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
inline constexpr bool kTimingIsJudged = false;
#else
inline constexpr bool kTimingIsJudged = true;
#endif

}  // namespace posecast::test
