#pragma once
#include <tl/expected.hpp>

#include "proto/wire.h"

namespace posecast::proto {

template <typename T>
using Result = tl::expected<T, ProtoError>;
using Fail = tl::unexpected<ProtoError>;

}  // namespace posecast::proto
