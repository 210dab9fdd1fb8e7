// posecast-client set: one `set` request (PROTOCOL.md §4) from the command
// line: a clip or layers, a crossfade, a rate and its ramp, pause, seek, root
// motion, level of detail.
// add-avatar, remove-avatar, reload: live scene changes (PROTOCOL.md §4).
#include <iostream>

#include <fmt/format.h>

#include "client/commands.h"
#include "client/connection.h"
#include "client/exit_codes.h"

namespace posecast::client {

namespace {

struct SetOptions {
  std::string host = "127.0.0.1";
  uint16_t port = 7400;
  std::string avatar;
  std::string clip;
  std::vector<std::string> layers;
  bool no_layers = false;
  std::optional<double> fade, rate, ramp, seek;
  std::optional<bool> paused;
  std::string root_motion;  // "off" | "in_place" | "apply"; empty: unchanged
  std::string lod;          // "auto" | "1" | "2" | "4"; empty: unchanged
  double timeout_s = 5;
  bool json = false;
};

// CLIP[,weight=W][,mask=NAME][,additive]: one entry of "layers".
tl::expected<proto::LayerRequest, std::string> parse_layer(const std::string& text) {
  proto::LayerRequest l;
  std::size_t start = 0;
  bool first = true;
  while (start <= text.size()) {
    const std::size_t end = std::min(text.find(',', start), text.size());
    const std::string part = text.substr(start, end - start);
    start = end + 1;
    if (first) {
      if (part.empty()) return tl::unexpected(std::string("a layer needs a clip"));
      l.clip = part;
      first = false;
    } else if (part == "additive") {
      l.additive = true;
    } else if (part.rfind("weight=", 0) == 0) {
      try {
        std::size_t used = 0;
        l.weight = std::stod(part.substr(7), &used);
        if (used != part.size() - 7) throw std::invalid_argument("trailing");
      } catch (const std::exception&) {
        return tl::unexpected(fmt::format("\"{}\": weight=W needs a number", part));
      }
    } else if (part.rfind("mask=", 0) == 0 && part.size() > 5) {
      l.mask = part.substr(5);
    } else {
      return tl::unexpected(fmt::format("\"{}\": expected weight=W, mask=NAME or additive", part));
    }
  }
  return l;
}

// One request, its reply of type `expect` (an error reply is the exit code's).
int send_one(const std::string& host, uint16_t port, double timeout_s, bool json, const proto::ControlRequest& req,
             std::string_view expect) {
  const Millis timeout(int64_t(timeout_s * 1000));
  Connection conn;
  auto fail = [](const ClientError& e) {
    std::cerr << "posecast-client: " << e.message << "\n";
    return exit_code_for(e.code);
  };
  if (auto c = conn.connect(host, port, timeout); !c) return fail(c.error());
  if (auto w = conn.handshake("posecast-client", timeout); !w) return fail(w.error());
  if (auto s = conn.send_request(req); !s) return fail(s.error());
  auto reply = conn.await_reply(std::string(expect), timeout, [](const Message&) {});
  if (!reply) return fail(reply.error());
  if (json) std::cout << reply->dump() << "\n";
  else if (reply->contains("avatar")) std::cout << (*reply)["avatar"].dump() << "\n";  // the avatar's id
  return kExitOk;
}

void add_lod_option(CLI::App* cmd, std::string& lod) {
  cmd->add_option("--lod", lod, "Level of detail: update every tick (1), every 2nd (2) or 4th (4), or auto (the tick budget chooses)")
      ->check(CLI::IsMember({"auto", "1", "2", "4"}));
}

// --lod's text, which add_lod_option checked, as the request's value; empty: not sent.
std::optional<uint8_t> lod_value(const std::string& lod) {
  if (lod.empty()) return std::nullopt;
  return lod == "auto" ? proto::kLodAuto : uint8_t(std::stoi(lod));
}

struct SceneEditOptions {
  std::string host = "127.0.0.1";
  uint16_t port = 7400;
  std::string name, file;
  bool builtin_demo = false;
  std::string lod;  // add-avatar: "auto" | "1" | "2" | "4"; empty: the server's default (auto)
  std::optional<int32_t> priority;
  double timeout_s = 5;
  bool json = false;
};

void add_scene_edit_command(CLI::App& app, int& exit_code, const std::string& name, const std::string& help,
                            proto::RequestType type, std::string_view expect) {
  auto o = std::make_shared<SceneEditOptions>();
  auto* cmd = app.add_subcommand(name, help);
  cmd->add_option("--host", o->host, "Server address")->capture_default_str();
  cmd->add_option("--port", o->port, "Server port")->capture_default_str();
  cmd->add_option("--name", o->name, "Avatar name")->required();
  if (type == proto::RequestType::kAddAvatar) {
    auto* file = cmd->add_option("--file", o->file, "glTF/GLB file, relative to the server's --assets folder");
    auto* demo = cmd->add_flag("--builtin-demo", o->builtin_demo, "The built-in demo avatar instead of a file");
    file->excludes(demo);
    add_lod_option(cmd, o->lod);
    cmd->add_option("--priority", o->priority, "Level of detail: higher is degraded later (default 0)")
        ->check(CLI::Range(-int32_t(proto::kMaxLodPriority), int32_t(proto::kMaxLodPriority)));
  }
  cmd->add_option("--timeout", o->timeout_s, "Seconds for connect, handshake and the reply, each")->capture_default_str();
  cmd->add_flag("--json", o->json, "Print the server's reply as JSON on stdout (else the avatar's id)");
  cmd->callback([o, type, expect, &exit_code] {
    proto::ControlRequest req;
    req.type = type;
    req.name = o->name;
    if (type == proto::RequestType::kAddAvatar) {
      if (o->builtin_demo) req.builtin = "demo";
      else if (!o->file.empty()) req.file = o->file;
      else {
        std::cerr << "posecast-client: add-avatar needs --file or --builtin-demo\n";
        exit_code = kExitUsage;
        return;
      }
      req.lod = lod_value(o->lod);
      req.priority = o->priority;
    }
    exit_code = send_one(o->host, o->port, o->timeout_s, o->json, req, expect);
  });
}

int run_set(const SetOptions& o) {
  proto::ControlRequest req;
  req.type = proto::RequestType::kSet;
  req.avatar = o.avatar;
  if (!o.clip.empty()) req.clip = o.clip;
  if (!o.layers.empty() || o.no_layers) {
    req.layers.emplace();
    for (const std::string& text : o.layers) {
      auto l = parse_layer(text);
      if (!l) {
        std::cerr << "posecast-client: --layer " << l.error() << "\n";
        return kExitUsage;
      }
      req.layers->push_back(std::move(*l));
    }
  }
  req.fade = o.fade;
  req.rate = o.rate;
  req.ramp = o.ramp;
  req.seek = o.seek;
  req.paused = o.paused;
  if (!o.root_motion.empty()) req.root_motion = anim::parse_root_motion_mode(o.root_motion);
  req.lod = lod_value(o.lod);
  // The server checks the request; what it refuses comes back as an error reply.
  return send_one(o.host, o.port, o.timeout_s, o.json, req, "ok");
}

}  // namespace

void add_control_commands(CLI::App& app, int& exit_code) {
  auto o = std::make_shared<SetOptions>();
  auto* cmd = app.add_subcommand("set", "Change what an avatar plays: clip or layers, crossfade, rate and ramp, pause, seek, root motion, level of detail");
  cmd->add_option("--host", o->host, "Server address")->capture_default_str();
  cmd->add_option("--port", o->port, "Server port")->capture_default_str();
  cmd->add_option("--avatar", o->avatar, "Avatar name or id")->required();
  auto* clip = cmd->add_option("--clip", o->clip, "Play this clip (name or index) alone");
  auto* layer = cmd->add_option("--layer", o->layers,
                                "A layer CLIP[,weight=W][,mask=NAME][,additive] (repeatable, at most 4; instead of --clip)");
  auto* none = cmd->add_flag("--no-layers", o->no_layers, "Play nothing: fade to the rest pose");
  clip->excludes(layer)->excludes(none);
  layer->excludes(none);
  cmd->add_option("--fade", o->fade, "Crossfade to the clip or layers over this many seconds (0..60)");
  cmd->add_option("--rate", o->rate, "Playback rate (-1000..1000)");
  cmd->add_option("--ramp", o->ramp, "Reach --rate linearly over this many seconds (0..60)");
  cmd->add_option("--paused", o->paused, "true or false");
  cmd->add_option("--seek", o->seek, "Seconds, clip-local, for every playing layer");
  cmd->add_option("--root-motion", o->root_motion,
                  "off (the clip as it is), in_place (horizontal travel and yaw removed) or apply (and walked across the floor)")
      ->check(CLI::IsMember({"off", "in_place", "apply"}));
  add_lod_option(cmd, o->lod);
  cmd->add_option("--timeout", o->timeout_s, "Seconds for connect, handshake and the reply, each")->capture_default_str();
  cmd->add_flag("--json", o->json, "Print the server's reply as JSON on stdout");
  cmd->callback([o, &exit_code] { exit_code = run_set(*o); });
  add_scene_edit_command(app, exit_code, "add-avatar", "Add an avatar to the running server's scene; prints its id",
                         proto::RequestType::kAddAvatar, "added");
  add_scene_edit_command(app, exit_code, "remove-avatar", "Remove an avatar: its subscribers get avatar_removed",
                         proto::RequestType::kRemoveAvatar, "removed");
  add_scene_edit_command(app, exit_code, "reload", "Re-import an avatar's file; a file that fails leaves the old one playing",
                         proto::RequestType::kReload, "reloaded");
}

}  // namespace posecast::client
