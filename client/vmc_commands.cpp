// vmc-send: plays a glTF clip as a VMC sender (a VTuber app's input, or a
// posecast-server --vmc-in), at a fixed rate on absolute deadlines.
#include <chrono>
#include <csignal>
#include <iostream>
#include <thread>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/udp.hpp>
#include <fmt/format.h>

#include "anim/gltf_import.h"
#include "anim/playback.h"
#include "anim/pose.h"
#include "client/commands.h"
#include "client/exit_codes.h"
#include "vmc/bone_map.h"
#include "vmc/osc_bundles.h"
#include "vmc/vmc_pose.h"

namespace posecast::client {

namespace {

volatile std::sig_atomic_t stop_sending = 0;
extern "C" void note_stop_sending(int) { stop_sending = 1; }

}  // namespace

void add_vmc_commands(CLI::App& app, int& exit_code) {
  auto* cmd = app.add_subcommand("vmc-send", "Play a glTF clip as a VMC sender (OSC over UDP) to HOST:PORT");
  struct Options {
    std::string file, clip = "0", to = "127.0.0.1:39539";
    int skin = 0, hz = 60;
    double seconds = 0;
  };
  auto opt = std::make_shared<Options>();
  cmd->add_option("FILE", opt->file, "glTF file (.glb or .gltf)")->required();
  cmd->add_option("--skin", opt->skin, "Skin index")->capture_default_str();
  cmd->add_option("--clip", opt->clip, "Clip name, else index")->capture_default_str();
  cmd->add_option("--to", opt->to, "VMC receiver HOST:PORT")->capture_default_str();
  cmd->add_option("--hz", opt->hz, "Frames per second")->check(CLI::Range(1, 240))->capture_default_str();
  cmd->add_option("--seconds", opt->seconds, "Stop after this long (0 = until Ctrl-C)")->check(CLI::Range(0.0, 86400.0));
  cmd->callback([opt, &exit_code] {
    auto asset = anim::import_gltf_file(opt->file);
    if (!asset) {
      std::cerr << "posecast-client: " << asset.error().message << "\n";
      exit_code = kExitUsage;
      return;
    }
    if (opt->skin < 0 || std::size_t(opt->skin) >= asset->skins.size()) {
      std::cerr << fmt::format("posecast-client: {} has {} skins\n", opt->file, asset->skins.size());
      exit_code = kExitUsage;
      return;
    }
    const anim::SkinAsset& skin = asset->skins[opt->skin];
    const anim::Clip rest = anim::build_rest_clip(skin.skeleton.rest_pose);
    const int clip = skin.clips.empty() ? -1 : anim::find_clip(*asset, opt->clip);
    if (!skin.clips.empty() && clip < 0) {
      std::cerr << fmt::format("posecast-client: {} has no clip \"{}\"\n", opt->file, opt->clip);
      exit_code = kExitUsage;
      return;
    }
    const anim::Clip& c = clip < 0 ? rest : skin.clips[clip];
    auto rig = vmc::build_vmc_rig(skin.skeleton);
    if (!rig) {
      std::cerr << "posecast-client: " << rig.error().message << "\n";
      exit_code = kExitUsage;
      return;
    }
    const auto colon = opt->to.rfind(':');
    if (colon == std::string::npos || colon == 0) {
      std::cerr << fmt::format("posecast-client: --to {}: expected HOST:PORT\n", opt->to);
      exit_code = kExitUsage;
      return;
    }
    boost::asio::io_context io;
    boost::asio::ip::udp::resolver resolver(io);
    boost::system::error_code ec;
    const auto to = resolver.resolve(opt->to.substr(0, colon), opt->to.substr(colon + 1), ec);
    if (ec || to.empty()) {
      std::cerr << fmt::format("posecast-client: --to {}: {}\n", opt->to, ec ? ec.message() : "expected HOST:PORT");
      exit_code = kExitUsage;
      return;
    }
    const auto endpoint = to.begin()->endpoint();
    boost::asio::ip::udp::socket socket(io, endpoint.protocol());
    vmc::VmcBundleWriter writer(*rig);
    anim::SkeletonPose pose(skin.skeleton);
    std::vector<vmc::VmcBonePose> bones(rig->bones.size());
    vmc::VmcBonePose root;
    std::cerr << fmt::format("vmc-send: {} bones of {} ({}), {} datagrams of {} bytes per frame, to {}\n",
                             rig->bones.size(), opt->file, vmc::to_string(rig->source), writer.datagram_count(),
                             writer.total_bytes(), opt->to);
    std::signal(SIGINT, note_stop_sending);
    std::signal(SIGTERM, note_stop_sending);
    const auto period = std::chrono::duration<double>(1.0 / opt->hz);
    const auto start = std::chrono::steady_clock::now();
    for (uint64_t k = 0; !stop_sending; ++k) {
      const double t = double(k) / opt->hz;
      if (opt->seconds > 0 && t > opt->seconds) break;
      const float sample = anim::wrap_time(t, c.duration, anim::WrapMode::kLoop);
      anim::update_pose(skin.skeleton, c, sample, pose);
      (void)vmc::VmcPoseJob{.rig = &*rig, .locals = pose.locals, .root = &root, .bones = bones}.Run();
      writer.write(root, bones, float(t));
      for (std::size_t d = 0; d < writer.datagram_count(); ++d) {
        const auto bytes = writer.datagram(d);
        socket.send_to(boost::asio::buffer(bytes.data(), bytes.size()), endpoint, 0, ec);  // a receiver not up yet is fine
      }
      std::this_thread::sleep_until(start + std::chrono::duration_cast<std::chrono::steady_clock::duration>(period * double(k + 1)));
    }
  });
}

}  // namespace posecast::client
