#pragma once
#include <cstdlib>

#include <fmt/format.h>

namespace posecast::client {

// A float as the double with the float's shortest decimal form, so JSON shows
// 0.1 rather than 0.10000000149011612 and still round-trips to the same float.
inline double json_number(float f) { return std::strtod(fmt::format("{}", f).c_str(), nullptr); }

}  // namespace posecast::client
