#include "vmc/osc_bundles.h"

#include <string>

#include "vmc/humanoid_bones.h"
#include "vmc/lo_args.h"

namespace posecast::vmc {

namespace {

constexpr const char* kRootAddress = "/VMC/Ext/Root/Pos";
constexpr const char* kBoneAddress = "/VMC/Ext/Bone/Pos";
constexpr const char* kOkAddress = "/VMC/Ext/OK";
constexpr const char* kTimeAddress = "/VMC/Ext/T";
// "#bundle\0" and the 8-byte time tag; each element adds its 4-byte size.
constexpr std::size_t kBundleHeaderBytes = 16;

lo_message pose_message(const char* name) {
  lo_message m = lo_message_new();
  if (m == nullptr) return nullptr;
  int err = lo_message_add_string(m, name);
  for (int i = 0; i < 7; ++i) err |= lo_message_add_float(m, i == 6 ? 1.0f : 0.0f);
  if (err != 0) {
    lo_message_free(m);
    return nullptr;
  }
  return m;
}

void store(lo_arg** argv, const VmcBonePose& p) {
  vmc::set_f(argv[1], p.position.x);
  vmc::set_f(argv[2], p.position.y);
  vmc::set_f(argv[3], p.position.z);
  vmc::set_f(argv[4], p.rotation.x);
  vmc::set_f(argv[5], p.rotation.y);
  vmc::set_f(argv[6], p.rotation.z);
  vmc::set_f(argv[7], p.rotation.w);
}

}  // namespace

VmcBundleWriter::VmcBundleWriter(const VmcRig& rig) {
  struct Pending {
    const char* address;
    lo_message message;
  };
  std::vector<Pending> messages;
  bool ok = true;
  auto add = [&](const char* address, lo_message m) {
    ok &= m != nullptr;
    messages.push_back({address, m});
  };
  add(kRootAddress, pose_message("root"));
  for (const VmcBone& b : rig.bones) add(kBoneAddress, pose_message(std::string(kHumanoidBones[b.humanoid]).c_str()));
  lo_message ok_message = lo_message_new();
  if (ok_message != nullptr && lo_message_add_int32(ok_message, 1) != 0) lo_message_free(ok_message), ok_message = nullptr;
  add(kOkAddress, ok_message);
  lo_message time_message = lo_message_new();
  if (time_message != nullptr && lo_message_add_float(time_message, 0) != 0)
    lo_message_free(time_message), time_message = nullptr;
  add(kTimeAddress, time_message);
  if (!ok) {
    for (const Pending& p : messages)
      if (p.message) lo_message_free(p.message);
    return;
  }
  // Greedy packing in order; a single message always fits (the longest bone
  // name makes a message of about 90 bytes).
  std::size_t used = 0;
  for (const Pending& p : messages) {
    const std::size_t element = 4 + lo_message_length(p.message, p.address);
    if (datagrams_.empty() || used + element > kMaxVmcDatagramBytes) {
      Datagram d;
      d.bundle = lo_bundle_new(LO_TT_IMMEDIATE);
      ok &= d.bundle != nullptr;
      datagrams_.push_back(std::move(d));
      used = kBundleHeaderBytes;
    }
    // The bundle takes a reference: lo_bundle_free_recursive frees the message with it.
    if (datagrams_.back().bundle == nullptr || lo_bundle_add_message(datagrams_.back().bundle, p.address, p.message) != 0) {
      lo_message_free(p.message);
      ok = false;
      continue;
    }
    used += element;
  }
  if (!ok) return;
  for (Datagram& d : datagrams_) {
    d.size = lo_bundle_length(d.bundle);
    d.bytes = std::make_unique<std::byte[]>(d.size);
  }
  root_args_ = lo_message_get_argv(messages.front().message);
  for (std::size_t i = 0; i < rig.bones.size(); ++i) bone_args_.push_back(lo_message_get_argv(messages[1 + i].message));
  time_args_ = lo_message_get_argv(messages.back().message);
  valid_ = root_args_ && time_args_;
  for (lo_arg** a : bone_args_) valid_ &= a != nullptr;
}

VmcBundleWriter::~VmcBundleWriter() {
  for (Datagram& d : datagrams_)
    if (d.bundle) lo_bundle_free_recursive(d.bundle);
}

bool VmcBundleWriter::write(const VmcBonePose& root, std::span<const VmcBonePose> bones, float time_s) {
  if (!valid_ || bones.size() != bone_args_.size()) return false;
  store(root_args_, root);
  for (std::size_t i = 0; i < bones.size(); ++i) store(bone_args_[i], bones[i]);
  vmc::set_f(time_args_[0], time_s);
  // Sizes are fixed (checked against the buffer every time all the same: a
  // liblo that measured differently must not write past it).
  for (Datagram& d : datagrams_) {
    if (lo_bundle_length(d.bundle) != d.size) return false;
    lo_bundle_serialise(d.bundle, d.bytes.get(), nullptr);
  }
  return true;
}

std::size_t VmcBundleWriter::total_bytes() const {
  std::size_t total = 0;
  for (const Datagram& d : datagrams_) total += d.size;
  return total;
}

}  // namespace posecast::vmc
