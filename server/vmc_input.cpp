#include "server/vmc_input.h"

#include <algorithm>
#include <chrono>
#include <charconv>

#include <boost/asio/ip/address.hpp>
#include <fmt/format.h>
#include <lo/lo_lowlevel.h>

#include "vmc/bone_map.h"
#include "vmc/osc_packet.h"
#include "vmc/vmc_pose.h"

namespace posecast::server {

namespace asio = boost::asio;
using asio::ip::udp;

namespace {

int64_t now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// A v4 sender reaches a dual-stack socket as ::ffff:a.b.c.d; allowed hosts are compared as v4.
asio::ip::address unmapped(const asio::ip::address& a) {
  if (a.is_v6() && a.to_v6().is_v4_mapped()) return asio::ip::make_address_v4(asio::ip::v4_mapped, a.to_v6());
  return a;
}

}  // namespace

tl::expected<VmcInputSpec, std::string> parse_vmc_input(const std::string& text) {
  const auto eq = text.find('=');
  if (eq == std::string::npos || eq == 0 || eq + 1 == text.size())
    return tl::unexpected(fmt::format("\"{}\": expected PORT=AVATAR", text));
  unsigned port = 0;
  const auto [end, err] = std::from_chars(text.data(), text.data() + eq, port);
  if (err != std::errc() || end != text.data() + eq || port > 65535)
    return tl::unexpected(fmt::format("\"{}\": port must be 0..65535", text));
  return VmcInputSpec{uint16_t(port), text.substr(eq + 1), {}};
}

VmcInput::VmcInput(asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars,
                   std::vector<std::map<std::string, std::string>> explicit_maps)
    : io_(io), avatars_(avatars), explicit_maps_(std::move(explicit_maps)) {}

VmcInput::~VmcInput() { close(); }

tl::expected<void, std::string> VmcInput::open(const std::vector<VmcInputSpec>& inputs, const std::string& bind) {
  if (inputs.size() > kMaxVmcInputs) return tl::unexpected(fmt::format("{} VMC inputs (limit {})", inputs.size(), kMaxVmcInputs));
  boost::system::error_code ec;
  const auto address = asio::ip::make_address(bind, ec);
  if (ec) return tl::unexpected(fmt::format("VMC input: bind address {}: {}", bind, ec.message()));
  for (const VmcInputSpec& in : inputs) {
    AvatarSim* avatar = nullptr;
    std::size_t index = 0;
    for (std::size_t i = 0; i < avatars_.size(); ++i)
      if (avatars_[i]->name() == in.avatar) avatar = avatars_[i].get(), index = i;
    if (avatar == nullptr) return tl::unexpected(fmt::format("VMC input port {}: no avatar \"{}\"", in.port, in.avatar));
    for (const auto& p : ports_)
      if (p->avatar == avatar) return tl::unexpected(fmt::format("VMC input: avatar \"{}\" has two inputs", in.avatar));
    auto rig = vmc::build_vmc_rig(avatar->skeleton(), explicit_maps_[index]);
    if (!rig) return tl::unexpected(fmt::format("VMC input: avatar \"{}\": {}", in.avatar, rig.error().message));
    auto port = std::make_unique<Port>(io_);
    port->avatar = avatar;
    avatar->pin();  // the port keeps its address
    port->bone_of.fill(-1);
    for (std::size_t b = 0; b < rig->bones.size(); ++b) port->bone_of[rig->bones[b].humanoid] = int16_t(b);
    port->current.bones.resize(rig->bones.size());
    port->current.received.resize(rig->bones.size(), 0);
    port->source = std::make_unique<LivePoseSource>(std::move(*rig));
    port->buffer = std::make_unique<std::byte[]>(kMaxVmcReceiveBytes);
    if (in.allow.size() > kMaxVmcAllowedHosts)
      return tl::unexpected(fmt::format("VMC input port {}: {} allowed hosts (limit {})", in.port, in.allow.size(), kMaxVmcAllowedHosts));
    udp::resolver resolver(io_);
    for (const std::string& host : in.allow) {
      const auto results = resolver.resolve(host, "0", udp::resolver::numeric_service, ec);
      if (ec || results.empty())
        return tl::unexpected(fmt::format("VMC input port {}: allowed host {}: {}", in.port, host, ec ? ec.message() : "no address"));
      for (const auto& r : results) port->allowed.push_back(unmapped(r.endpoint().address()));
    }
    const udp::endpoint local(address, in.port);
    port->socket.open(local.protocol(), ec);
    if (!ec) port->socket.bind(local, ec);
    if (ec) return tl::unexpected(fmt::format("VMC input {}:{}: {}", bind, in.port, ec.message()));
    port->bound_port = port->socket.local_endpoint(ec).port();
    ports_.push_back(std::move(port));
  }
  // Only once every port is open: from here the avatars play their senders.
  for (auto& p : ports_) p->avatar->set_live_source(p->source.get());
  return {};
}

void VmcInput::start() {
  for (auto& p : ports_) receive(*p);
}

void VmcInput::close() {
  closed_ = true;
  boost::system::error_code ignored;
  for (auto& p : ports_) p->socket.close(ignored);
}

void VmcInput::receive(Port& p) {
  p.socket.async_receive_from(asio::buffer(p.buffer.get(), kMaxVmcReceiveBytes), p.from,
                              [this, &p](const boost::system::error_code& ec, std::size_t size) {
                                if (closed_ || ec == asio::error::operation_aborted) return;
                                if (!ec) on_datagram(p, size);
                                receive(p);  // a transient error (ICMP) must not end the input
                              });
}

void VmcInput::on_datagram(Port& p, std::size_t size) {
  ++p.stats.datagrams;
  const int64_t now = now_ns();
  // One sender per port (the header's rule): another is heard once the first
  // fell silent, or at any time when its host is allowed.
  const bool sender_live = p.has_sender && now - p.sender_seen_ns <= kLiveStaleNs;
  const bool from_sender = !sender_live || p.from == p.sender;
  if (!from_sender && std::find(p.allowed.begin(), p.allowed.end(), unmapped(p.from.address())) == p.allowed.end()) {
    ++p.stats.rejected;
    return;
  }
  // Bundles need nothing of ours: only their messages change the pose.
  struct Visitor {
    VmcInput& input;
    Port& port;
    bool changed = false;
    void on_bundle(std::span<const std::byte>) {}
    bool on_message(std::span<const std::byte> bytes) { return input.apply_message(port, bytes, changed); }
  } visitor{*this, p};
  if (!vmc::walk_osc_packet(std::span<const std::byte>(p.buffer.get(), size), visitor)) ++p.stats.malformed;
  const bool changed = visitor.changed;
  if (!changed) return;
  if (from_sender) {
    p.sender = p.from;
    p.has_sender = true;
    p.sender_seen_ns = now;
  }
  p.current.received_ns = now;
  LivePose& back = p.source->back();
  back.root = p.current.root;
  std::copy(p.current.bones.begin(), p.current.bones.end(), back.bones.begin());
  std::copy(p.current.received.begin(), p.current.received.end(), back.received.begin());
  back.received_ns = now;
  p.source->publish();
}

bool VmcInput::apply_message(Port& p, std::span<const std::byte> bytes, bool& changed) {
  int result = 0;
  // liblo validates the whole message (strings terminated and padded, type
  // tags, argument sizes within the span); it does not write to the bytes.
  lo_message m = lo_message_deserialise(const_cast<std::byte*>(bytes.data()), bytes.size(), &result);
  if (m == nullptr) return false;
  const vmc::VmcAddress address = vmc::classify_address(reinterpret_cast<const char*>(bytes.data()));  // terminated: liblo checked
  bool ok = true;
  if (address == vmc::VmcAddress::kRootPos || address == vmc::VmcAddress::kBonePos) {
    const auto pose = vmc::read_pose_message(m);
    ok = pose.has_value();
    if (ok) {
      const anim::Vec3 position = vmc::from_unity(pose->position);
      const anim::Quat rotation = anim::normalize(vmc::from_unity(pose->rotation));
      if (address == vmc::VmcAddress::kRootPos) {
        p.current.root.translation = position;
        p.current.root.rotation = rotation;
        changed = true;
        ++p.stats.bones;
      } else if (const auto h = vmc::find_humanoid_bone(pose->name); h && p.bone_of[*h] >= 0) {
        const auto b = std::size_t(p.bone_of[*h]);
        p.current.bones[b].translation = position;
        p.current.bones[b].rotation = rotation;
        p.current.received[b] = 1;
        changed = true;
        ++p.stats.bones;
      }
    }
  }
  lo_message_free(m);
  return ok;
}

}  // namespace posecast::server
