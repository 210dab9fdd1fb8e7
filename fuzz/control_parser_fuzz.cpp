// Fuzzes the server's control-request parser on arbitrary text.
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "proto/control.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  posecast::proto::RequestFailure failure;
  auto r = posecast::proto::parse_request(text, &failure);
  if (r) (void)posecast::proto::to_json_text(*r);  // a parsed request must serialise
  return 0;
}
