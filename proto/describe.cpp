#include "proto/describe.h"

#include <algorithm>
#include <cmath>

#include "anim/clip_bounds.h"
#include "proto/quantize.h"

namespace posecast::proto {

namespace {

std::string clipped(std::string s) {
  if (s.size() > kMaxStringBytes) s.resize(kMaxStringBytes);
  return s;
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
  m.avatar_name = clipped(std::move(avatar_name));
  m.source = clipped(std::move(source));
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
