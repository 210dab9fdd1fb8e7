#include "server/vmc_output.h"

#include <algorithm>
#include <charconv>

#include <boost/asio/ip/address.hpp>
#include <fmt/format.h>

#include "proto/pose_frame.h"
#include "proto/wire.h"
#include "server/log.h"

namespace posecast::server {

namespace asio = boost::asio;
using asio::ip::udp;

VmcOutput::VmcOutput(asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, int hz)
    : io_(io), avatars_(avatars), hz_(hz), socket_v4_(io), socket_v6_(io) {}

VmcOutput::~VmcOutput() { close(); }

tl::expected<void, std::string> VmcOutput::open(const std::vector<VmcTarget>& targets, uint32_t rate_divisor) {
  if (targets.empty()) return {};
  if (targets.size() > kMaxVmcTargets) return tl::unexpected(fmt::format("{} VMC outputs (limit {})", targets.size(), kMaxVmcTargets));
  if (rate_divisor < 1 || rate_divisor > kMaxVmcRateDivisor)
    return tl::unexpected(fmt::format("VMC rate divisor {} (must be 1..{})", rate_divisor, kMaxVmcRateDivisor));
  divisor_ = rate_divisor;
  udp::resolver resolver(io_);
  for (const VmcTarget& t : targets) {
    boost::system::error_code ec;
    const auto results = resolver.resolve(t.host, std::to_string(t.port), udp::resolver::numeric_service, ec);
    if (ec || results.empty())
      return tl::unexpected(fmt::format("VMC output {}:{}: {}", t.host, t.port, ec ? ec.message() : "no address"));
    const udp::endpoint destination = results.begin()->endpoint();
    udp::socket& socket = destination.address().is_v4() ? socket_v4_ : socket_v6_;
    if (!socket.is_open()) {
      socket.open(destination.protocol(), ec);
      if (!ec) socket.non_blocking(true, ec);  // the I/O thread never waits on UDP
      if (ec) return tl::unexpected(fmt::format("VMC output {}:{}: socket: {}", t.host, t.port, ec.message()));
    }
    const bool matched = t.avatar.empty() || std::any_of(avatars_.begin(), avatars_.end(), [&](const auto& a) {
                           return a && a->name() == t.avatar;
                         });
    if (!matched) return tl::unexpected(fmt::format("VMC output {}:{}: no avatar \"{}\"", t.host, t.port, t.avatar));
    targets_.push_back({t.avatar, destination});
  }
  for (const auto& a : avatars_)
    if (a)
      if (auto attached = attach(*a, false); !attached) return attached;
  // Subscribed last, once nothing can fail: the tick starts encoding TRS_F32 for them.
  for (auto& c : channels_) subscribe(*c);
  return {};
}

tl::expected<void, std::string> VmcOutput::attach(AvatarSim& avatar, bool subscribe_now) {
  std::vector<udp::endpoint> destinations;
  for (const Target& t : targets_)
    if (t.avatar.empty() || t.avatar == avatar.name()) destinations.push_back(t.destination);
  if (destinations.empty()) return {};
  auto rig = vmc::build_vmc_rig(avatar.skeleton(), avatar.spec().vmc_bones);
  if (!rig) return tl::unexpected(fmt::format("VMC output: avatar \"{}\": {}", avatar.name(), rig.error().message));
  auto c = std::make_unique<Channel>();
  c->avatar = &avatar;
  c->rig = std::move(*rig);
  c->locals.resize(avatar.skeleton().node_count());
  c->bones.resize(c->rig.bones.size());
  c->writer = std::make_unique<vmc::VmcBundleWriter>(c->rig);
  if (!c->writer->valid()) return tl::unexpected(fmt::format("VMC output: avatar \"{}\": liblo could not build the bundles", avatar.name()));
  c->destinations = std::move(destinations);
  if (subscribe_now) subscribe(*c);
  channels_.push_back(std::move(c));
  return {};
}

void VmcOutput::subscribe(Channel& c) {
  PoseStream& stream = c.avatar->enable_stream(StreamKind::kTrsF32);
  c.subscriber = StreamSubscriber(stream);
  if (divisor_ == 1) c.fill_subscriber = c.avatar->subscribe_fill(StreamKind::kTrsF32);
}

void VmcOutput::detach(const AvatarSim& avatar) {
  // The subscribers end here, while the avatar is still allocated.
  std::erase_if(channels_, [&](const std::unique_ptr<Channel>& c) { return c->avatar == &avatar; });
}

void VmcOutput::attach_live(AvatarSim& avatar) {
  if (targets_.empty()) return;
  if (auto attached = attach(avatar, true); !attached) {
    // A start-up avatar without a bone map stops the server; one added at
    // run time plays on for its other clients, and the log says why VMC
    // receivers do not see it.
    ++stats_.unmapped_avatars;
    log_event(LogLevel::kWarn, "vmc_out_skipped", {{"avatar", avatar.name()}, {"reason", attached.error()}});
  }
}

void VmcOutput::on_avatar_added(AvatarSim& added, const Glb&) { attach_live(added); }

void VmcOutput::on_avatar_replaced(const AvatarSim& old, AvatarSim& replacement, const Glb&) {
  detach(old);
  attach_live(replacement);
}

void VmcOutput::on_avatar_removed(const AvatarSim& removed) { detach(removed); }

void VmcOutput::on_fanout() {
  for (auto& cp : channels_) {
    Channel& c = *cp;
    if (!c.subscriber.active()) continue;
    const SharedFrame* frame = c.avatar->io_latest()[std::size_t(StreamKind::kTrsF32)];
    if (frame == nullptr || frame->sequence() % divisor_ != 0 || frame->bytes().size() < proto::kHeaderBytes ||
        (frame->interpolated() && !c.fill_subscriber.active()))
      continue;
    const std::span<const std::byte> body = frame->bytes().subspan(proto::kHeaderBytes);
    const auto header = proto::decode_pose(c.avatar->layout(), body, proto::PoseOutput{c.locals, {}});
    if (!header) continue;  // our own encoder's frame: cannot fail
    // Root motion (PROTOCOL.md §6): the in-place pose stands at the world
    // transform, which VMC carries in /VMC/Ext/Root/Pos: put it above the
    // top node of the root chain, whose composition the root pose is.
    if (header->root_moved() && !c.rig.root_chain.empty()) {
      const proto::WorldTransform& w = header->world;
      const anim::Transform world{w.translation, anim::quat_from_axis_angle({0, 1, 0}, w.yaw), {1, 1, 1}};
      anim::Transform& top = c.locals[std::size_t(c.rig.root_chain.front())];
      top = vmc::compose(world, top);
    }
    const vmc::VmcPoseJob job{.rig = &c.rig, .locals = c.locals, .root = &c.root_pose, .bones = c.bones};
    if (!job.Run()) continue;
    if (!c.writer->write(c.root_pose, c.bones, float(double(header->tick) / hz_))) continue;
    ++stats_.frames;
    for (const udp::endpoint& to : c.destinations) {
      udp::socket& socket = to.address().is_v4() ? socket_v4_ : socket_v6_;
      for (std::size_t d = 0; d < c.writer->datagram_count(); ++d) {
        boost::system::error_code ec;
        const auto bytes = c.writer->datagram(d);
        socket.send_to(asio::buffer(bytes.data(), bytes.size()), to, 0, ec);
        if (!ec) ++stats_.datagrams_sent;
        else if (ec == asio::error::would_block || ec == asio::error::try_again) ++stats_.datagrams_dropped;
        else ++stats_.send_errors;
      }
    }
  }
}

void VmcOutput::close() {
  for (auto& c : channels_) c->subscriber.reset(), c->fill_subscriber.reset();
  boost::system::error_code ignored;
  socket_v4_.close(ignored);
  socket_v6_.close(ignored);
}

}  // namespace posecast::server
