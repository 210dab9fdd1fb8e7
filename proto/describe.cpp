#include "proto/describe.h"

#include <algorithm>
#include <cmath>

#include "anim/clip_bounds.h"
#include "proto/quantize.h"

namespace posecast::proto {

namespace {

// A name from a file or an option as a str8: decoders accept only UTF-8
// (file names need not be), so each byte that starts no well-formed sequence
// becomes U+FFFD, and a name over kMaxStringBytes is cut before the first
// character that would not fit whole.
std::string clipped(std::string_view s) {
  static constexpr std::string_view kReplacement = "\xef\xbf\xbd";  // U+FFFD
  std::string out;
  for (std::size_t at = 0; at < s.size();) {
    const std::size_t n = utf8_sequence_length(s, at);
    const std::string_view piece = n ? s.substr(at, n) : kReplacement;
    if (out.size() + piece.size() > kMaxStringBytes) break;
    out += piece;
    at += n ? n : 1;
  }
  return out;
}

}  // namespace

QuantizationInfo quantization_for(const anim::SkinAsset& skin) {
  anim::Box3 box;
  for (const auto& t : skin.skeleton.rest_pose) box.add(t.translation);
  for (const auto& clip : skin.clips) {
    const anim::Box3 b = anim::translation_bounds(clip);
    if (!b.empty()) {
      box.add(b.min);
      box.add(b.max);
    }
  }
  QuantizationInfo q;
  q.rotation_bits = kDefaultRotationBits;
  q.translation_bits = kDefaultTranslationBits;
  auto pad = [](float lo, float hi, float& out_lo, float& out_hi) {
    const float margin = std::max(1e-6f, (hi - lo) * 1e-6f);
    out_lo = lo - margin;
    out_hi = hi + margin;
  };
  pad(box.min.x, box.max.x, q.translation_min.x, q.translation_max.x);
  pad(box.min.y, box.max.y, q.translation_min.y, q.translation_max.y);
  pad(box.min.z, box.max.z, q.translation_min.z, q.translation_max.z);
  return q;
}

SkeletonMessage describe_avatar(const anim::SkinAsset& skin, const std::vector<std::string>& clip_names,
                                uint32_t avatar_id, std::string avatar_name, std::string source) {
  const anim::Skeleton& sk = skin.skeleton;
  SkeletonMessage m;
  m.avatar_id = avatar_id;
  m.avatar_name = clipped(avatar_name);
  m.source = clipped(source);
  m.skin_name = clipped(sk.skin_name);
  for (std::size_t i = 0; i < sk.node_count(); ++i)
    m.nodes.push_back({sk.parents[i], sk.gltf_nodes[i], int16_t(sk.node_joint[i]), clipped(sk.node_names[i]), sk.rest_pose[i]});
  for (std::size_t j = 0; j < sk.joint_count(); ++j) m.joints.push_back({uint16_t(sk.joint_nodes[j]), sk.inverse_binds[j]});
  for (std::size_t c = 0; c < skin.clips.size(); ++c)
    m.clips.push_back({uint16_t(c), clipped(c < clip_names.size() ? clip_names[c] : ""), skin.clips[c].duration});
  m.quantization = quantization_for(skin);
  return m;
}

}  // namespace posecast::proto
