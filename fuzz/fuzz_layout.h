#pragma once
// The avatar layout the frame fuzzer decodes POSE frames against: the
// demo humanoid, built once (SKELETON messages found in the input replace it,
// so the fuzzer also exercises layouts it invents).
#include "anim/gltf_import.h"
#include "anim/rig_document.h"
#include "proto/describe.h"
#include "proto/pose_frame.h"

namespace posecast::fuzz {

inline const proto::SkeletonMessage& demo_skeleton() {
  static const proto::SkeletonMessage m = [] {
    const auto asset = *anim::import_gltf_memory(anim::write_glb(anim::make_demo_humanoid()), "demo.glb");
    return proto::describe_avatar(asset.skins[0], asset.clip_names, 0, "demo-0", "demo.glb");
  }();
  return m;
}

}  // namespace posecast::fuzz
