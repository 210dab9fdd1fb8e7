#pragma once
// VmcBundleWriter: one avatar's VMC frame as OSC bundles, through liblo.
//   /VMC/Ext/Root/Pos  s "root", 3 f position, 4 f rotation
//   /VMC/Ext/Bone/Pos  s HumanBodyBones name, 3 f local position, 4 f local rotation (per rig bone)
//   /VMC/Ext/OK        i 1 (a model is loaded)
//   /VMC/Ext/T         f seconds
// in that order, packed greedily into bundles of at most kMaxVmcDatagramBytes
// (each bundle is one UDP datagram with its own time tag, "immediately").
//
// Every message, bundle and output buffer is built once, in the
// constructor: message sizes do not depend on the values, so the packing is
// fixed. write() only stores the new floats into the messages' argument
// storage (lo_message_get_argv points into it) and lets lo_bundle_serialise
// write each bundle into its preallocated buffer: no allocation per frame.
// Not copyable; single-threaded.
#include <cstddef>
#include <memory>
#include <span>
#include <vector>

#include <lo/lo_lowlevel.h>

#include "vmc/bone_map.h"
#include "vmc/vmc_pose.h"

namespace posecast::vmc {

// Below the common 1,280-byte IPv6 minimum MTU less headers, and far below
// Ethernet's 1,500: a VMC datagram is never fragmented.
inline constexpr std::size_t kMaxVmcDatagramBytes = 1200;

class VmcBundleWriter {
 public:
  explicit VmcBundleWriter(const VmcRig& rig);
  ~VmcBundleWriter();
  VmcBundleWriter(const VmcBundleWriter&) = delete;
  VmcBundleWriter& operator=(const VmcBundleWriter&) = delete;

  // False when liblo could not build the messages (out of memory).
  bool valid() const { return valid_; }
  // bones: one per rig bone, in rig order. Returns false (nothing written)
  // when the sizes do not match the rig.
  bool write(const VmcBonePose& root, std::span<const VmcBonePose> bones, float time_s);

  std::size_t datagram_count() const { return datagrams_.size(); }
  std::span<const std::byte> datagram(std::size_t i) const {
    return {datagrams_[i].bytes.get(), datagrams_[i].size};
  }
  std::size_t total_bytes() const;

 private:
  struct Datagram {
    lo_bundle bundle = nullptr;
    std::unique_ptr<std::byte[]> bytes;
    std::size_t size = 0;
  };
  std::vector<Datagram> datagrams_;
  std::vector<lo_arg**> bone_args_;  // per bone: argv (0 = name, 1..7 = floats)
  lo_arg** root_args_ = nullptr;
  lo_arg** time_args_ = nullptr;
  bool valid_ = false;
};

}  // namespace posecast::vmc
