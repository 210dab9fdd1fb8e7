#include "proto/wire.h"

namespace posecast::proto {

std::string_view to_string(ProtoError e) {
  switch (e) {
    case ProtoError::kTruncated: return "truncated";
    case ProtoError::kTooLarge: return "too_large";
    case ProtoError::kBadMagic: return "bad_magic";
    case ProtoError::kUnsupportedVersion: return "unsupported_version";
    case ProtoError::kUnknownType: return "unknown_type";
    case ProtoError::kBadReserved: return "bad_reserved";
    case ProtoError::kBadCount: return "bad_count";
    case ProtoError::kOutOfRange: return "out_of_range";
    case ProtoError::kNonFinite: return "non_finite";
    case ProtoError::kBadString: return "bad_string";
    case ProtoError::kTrailingBytes: return "trailing_bytes";
    case ProtoError::kBadJson: return "bad_json";
    case ProtoError::kBadField: return "bad_field";
    case ProtoError::kUnsupportedEncoding: return "unsupported_encoding";
  }
  return "unknown_error";
}

std::string_view to_string(Encoding e) {
  switch (e) {
    case Encoding::kMat43F32: return "MAT43_F32";
    case Encoding::kTrsF32: return "TRS_F32";
    case Encoding::kTrsQ: return "TRS_Q";
    case Encoding::kDeltaReserved: return "DELTA";
  }
  return "?";
}

std::string_view to_string(Space s) {
  switch (s) {
    case Space::kLocal: return "local";
    case Space::kModel: return "model";
    case Space::kPalette: return "palette";
  }
  return "?";
}

bool parse_encoding(std::string_view name, Encoding& out) {
  for (Encoding e : {Encoding::kMat43F32, Encoding::kTrsF32, Encoding::kTrsQ})
    if (name == to_string(e)) return out = e, true;
  return false;
}

bool parse_space(std::string_view name, Space& out) {
  for (Space s : {Space::kLocal, Space::kModel, Space::kPalette})
    if (name == to_string(s)) return out = s, true;
  return false;
}

bool encoding_allows(Encoding e, Space s) {
  if (e == Encoding::kMat43F32) return true;
  return (e == Encoding::kTrsF32 || e == Encoding::kTrsQ) && s == Space::kLocal;
}

}  // namespace posecast::proto
