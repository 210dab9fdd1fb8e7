#pragma once
// VmcOutput: sends avatars' poses to VMC receivers (VSeeFace, VNyan, Warudo,
// EVMC4U) as OSC bundles over UDP (vmc/osc_bundles.h).
//
// Where it sits: a VMC output is one more consumer of the encode-once
// pipeline, not a second pose path. Per targeted avatar it holds a
// StreamSubscriber on the avatar's TRS_F32 local stream, exactly as a client
// subscription does, so the tick thread encodes that frame once whoever
// consumes it (TCP, WebSocket, VMC) and does no VMC work at all. On the I/O
// thread, after the registry's fan-out has taken each stream's newest frame
// (AvatarSim::io_latest), on_fanout() decodes it with proto's decoder
// (TRS_F32 is f32, exact), converts it (VmcPoseJob), writes the bundles once
// per avatar (VmcBundleWriter) and sends them to every destination of that
// avatar with non-blocking send_to on one UDP socket: the tick never waits
// on UDP, and a full socket buffer drops the datagram (counted). Everything
// is sized in open(); on_fanout() allocates nothing.
// The avatars sent follow the scene (SceneObserver): an avatar added at run
// time that a target names, or any with a target for every avatar, gets a
// channel; a removed one loses its channel before it is retired; a reloaded
// one gets a new channel for its new skeleton.
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/udp.hpp>
#include <tl/expected.hpp>

#include "server/avatar_sim.h"
#include "server/scene.h"
#include "server/scene_observer.h"
#include "server/vmc_target.h"
#include "vmc/bone_map.h"
#include "vmc/osc_bundles.h"
#include "vmc/vmc_pose.h"

namespace posecast::server {

inline constexpr uint32_t kMaxVmcRateDivisor = 240;
inline constexpr std::size_t kMaxVmcTargets = 64;

struct VmcOutputStats {
  uint64_t datagrams_sent = 0;
  uint64_t datagrams_dropped = 0;  // socket buffer full (would block)
  uint64_t send_errors = 0;        // e.g. ICMP port unreachable reported on a later send
  uint64_t frames = 0;             // avatar frames written
  uint64_t unmapped_avatars = 0;   // added or reloaded at run time, targeted, but with no VMC bone map (logged)
};

class VmcOutput final : public SceneObserver {
 public:
  VmcOutput(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, int hz);
  ~VmcOutput();
  VmcOutput(const VmcOutput&) = delete;
  VmcOutput& operator=(const VmcOutput&) = delete;

  // Resolves the targets, builds each targeted avatar's bone map and
  // bundles, opens the socket and subscribes. An error names the target or
  // the avatar. No targets: nothing is opened.
  tl::expected<void, std::string> open(const std::vector<VmcTarget>& targets, uint32_t rate_divisor);
  // I/O thread, after SessionRegistry::fan_out.
  void on_fanout();
  void close();
  const VmcOutputStats& stats() const { return stats_; }
  std::size_t channel_count() const { return channels_.size(); }

  // I/O thread, live scene changes (nothing while closed).
  void on_avatar_added(AvatarSim& added, const Glb&) override;
  void on_avatar_replaced(const AvatarSim& old, AvatarSim& replacement, const Glb&) override;
  void on_avatar_removed(const AvatarSim& removed) override;

 private:
  struct Target {
    std::string avatar;  // empty: every avatar
    boost::asio::ip::udp::endpoint destination;
  };
  struct Channel {
    AvatarSim* avatar = nullptr;
    vmc::VmcRig rig;
    std::vector<anim::Transform> locals;
    vmc::VmcBonePose root_pose;
    std::vector<vmc::VmcBonePose> bones;
    std::unique_ptr<vmc::VmcBundleWriter> writer;
    std::vector<boost::asio::ip::udp::endpoint> destinations;
    StreamSubscriber subscriber;
    // VMC receivers show what arrives: without a divisor, an avatar at a
    // reduced level of detail sends them interpolated frames in between.
    StreamSubscriber fill_subscriber;
  };

  boost::asio::io_context& io_;
  // A channel for `avatar` to every target naming it (or every avatar), or
  // none when no target does; an error names the avatar. Subscribes the
  // channel when `subscribe` (open() subscribes last, once nothing failed).
  tl::expected<void, std::string> attach(AvatarSim& avatar, bool subscribe);
  void detach(const AvatarSim& avatar);
  void subscribe(Channel& c);
  // A run-time add or reload.
  void attach_live(AvatarSim& avatar);

  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  const int hz_;
  std::vector<Target> targets_;
  uint32_t divisor_ = 1;
  std::vector<std::unique_ptr<Channel>> channels_;
  boost::asio::ip::udp::socket socket_v4_, socket_v6_;
  VmcOutputStats stats_;
};

}  // namespace posecast::server
