#include "server/scene_editor.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <boost/asio/post.hpp>
#include <fmt/format.h>

#include "anim/limits.h"
#include "anim/rig_document.h"
#include "server/peer.h"
#include "server/session_registry.h"
#include "server/udp_channel.h"

namespace posecast::server {

namespace fs = std::filesystem;

namespace {

tl::unexpected<SceneEditError> edit_error(std::string code, std::string message) {
  return tl::unexpected(SceneEditError{std::move(code), std::move(message)});
}

bool inside(const fs::path& root, const fs::path& p) {
  const auto [r, q] = std::mismatch(root.begin(), root.end(), p.begin(), p.end());
  return r == root.end() && q != p.end();  // below root, not root itself
}

struct Fd {
  int fd = -1;
  ~Fd() {
    if (fd >= 0) ::close(fd);
  }
};

nlohmann::json avatar_event(std::string_view event, const AvatarSim& a) {
  return {{"type", "event"}, {"event", event}, {"avatar", a.id()}, {"name", a.name()}};
}

}  // namespace

tl::expected<AssetBytes, SceneEditError> read_asset(const fs::path& assets, const std::string& relative) {
  if (assets.empty()) return edit_error("outside_assets", "this server was started without --assets");
  const fs::path rel(relative);
  if (rel.empty() || rel.is_absolute() || rel.has_root_name() || rel.has_root_directory())
    return edit_error("outside_assets", fmt::format("\"{}\": a path relative to the assets folder", relative));
  for (const fs::path& part : rel)
    if (part == "..") return edit_error("outside_assets", fmt::format("\"{}\": \"..\" is not allowed", relative));
  std::error_code ec;
  const fs::path resolved = fs::canonical(assets / rel, ec);  // follows every link
  if (ec) return edit_error("import_failed", fmt::format("\"{}\": {}", relative, ec.message()));
  if (!inside(assets, resolved)) return edit_error("outside_assets", fmt::format("\"{}\" leads outside the assets folder", relative));
  Fd f{::open(resolved.c_str(), O_RDONLY | O_CLOEXEC | O_NOFOLLOW | O_NONBLOCK)};
  if (f.fd < 0) return edit_error("import_failed", fmt::format("\"{}\": cannot open", relative));
  // The tree may have changed between canonical() and open(): what was opened is what counts.
  const fs::path opened = fs::read_symlink(fs::path("/proc/self/fd") / std::to_string(f.fd), ec);
  if (ec || !inside(assets, opened)) return edit_error("outside_assets", fmt::format("\"{}\" leads outside the assets folder", relative));
  struct stat st{};
  if (::fstat(f.fd, &st) != 0 || !S_ISREG(st.st_mode)) return edit_error("import_failed", fmt::format("\"{}\": not a regular file", relative));
  if (uint64_t(st.st_size) > anim::kMaxGltfFileBytes)
    return edit_error("import_failed", fmt::format("\"{}\": {} bytes (limit {})", relative, st.st_size, anim::kMaxGltfFileBytes));
  AssetBytes out{std::vector<uint8_t>(std::size_t(st.st_size)), opened};
  std::size_t got = 0;
  while (got < out.bytes.size()) {
    const ssize_t n = ::read(f.fd, out.bytes.data() + got, out.bytes.size() - got);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return edit_error("import_failed", fmt::format("\"{}\": read failed", relative));
    got += std::size_t(n);
  }
  return out;
}

SceneEditor::SceneEditor(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars,
                         TickAvatars& tick_avatars, SessionRegistry& registry, fs::path assets,
                         const std::vector<LoadedAvatar>& scene)
    : io_(io), avatars_(avatars), tick_avatars_(tick_avatars), registry_(registry) {
  std::error_code ec;
  if (!assets.empty()) assets_ = fs::canonical(assets, ec);
  if (ec) assets_.clear();  // ServerApp checked it; a folder gone since refuses every file
  // Each start-up import once (import_key makes a file's path canonical),
  // before the worker's first job.
  std::set<const anim::GltfAsset*> seeded;
  for (const LoadedAvatar& a : scene)
    if (seeded.insert(a.asset.get()).second) imports_.put(import_key(a.spec), {a.asset, a.glb});
}

SceneEditor::~SceneEditor() { worker_.join(); }

AvatarSim* SceneEditor::find(const std::string& name) const {
  for (const auto& a : avatars_)
    if (a && a->name() == name) return a.get();
  return nullptr;
}

SceneEditor::Imported SceneEditor::import(AvatarSpec spec) {
  tl::expected<std::vector<uint8_t>, anim::ImportError> glb;
  std::string key, import_name = spec.file;  // what the cache knows it by; what the importer's messages name
  std::string folder;  // the file's: confines what else it names (its buffers are packed in)
  if (auto builtin = builtin_glb(spec)) {
    glb = std::move(builtin->glb);
    key = import_key(spec);
    import_name = std::move(builtin->import_name);
  } else {
    auto bytes = read_asset(assets_, spec.file);
    if (!bytes) return tl::unexpected(bytes.error());
    glb = anim::memory_as_glb(bytes->bytes, spec.file, bytes->path.parent_path().string());
    key = import_key(spec, bytes->path);
    folder = bytes->path.parent_path().string();
  }
  if (!glb) return edit_error("import_failed", fmt::format("\"{}\": {}", spec.file, glb.error().message));
  // The GLB the cache compares is what is parsed (every buffer packed in):
  // no second read of them that could find a .bin changed in between.
  auto shared = imports_.get(key, std::move(*glb), [&](std::span<const uint8_t> packed) {
    return anim::import_gltf_memory(packed, import_name, folder);
  });
  if (!shared) return edit_error("import_failed", fmt::format("\"{}\": {}", spec.file, shared.error().message));
  auto loaded = load_avatar(spec, std::move(shared->asset), std::move(shared->glb));
  if (!loaded) return edit_error("import_failed", loaded.error().message);
  return std::move(*loaded);
}

bool SceneEditor::refuse_edit(Peer& peer, const proto::ControlRequest& req, AvatarSim** target) {
  auto refuse = [&](std::string_view code, std::string message) {
    peer.send_json(proto::make_error(req.id, code, message));
    return true;
  };
  if (relay_) return refuse("relay_scene", "this server relays its scene from NATS; change it on the publishing server");
  if (pending_.contains(req.name))
    return refuse("busy", fmt::format("avatar \"{}\" has an import in progress", req.name));
  if (pending_.size() >= kMaxPendingImports) return refuse("busy", fmt::format("{} imports in progress", pending_.size()));
  if (target == nullptr) return false;
  *target = find(req.name);
  if (*target == nullptr) return refuse("unknown_avatar", fmt::format("no avatar \"{}\"", req.name));
  if ((*target)->relayed()) return refuse("relayed_avatar", fmt::format("avatar \"{}\" is relayed from another server", req.name));
  if ((*target)->pinned())
    return refuse("avatar_in_use", fmt::format("avatar \"{}\" is played through VMC", req.name));
  return false;
}

void SceneEditor::publish(std::vector<std::unique_ptr<AvatarSim>> retired) {
  std::vector<AvatarSim*> by_id(avatars_.size(), nullptr);
  for (std::size_t i = 0; i < avatars_.size(); ++i) by_id[i] = avatars_[i].get();
  tick_avatars_.publish(std::move(by_id), std::move(retired));
}

void SceneEditor::add(Peer& peer, const proto::ControlRequest& req) {
  if (refuse_edit(peer, req, nullptr)) return;
  if (find(req.name)) return peer.send_json(proto::make_error(req.id, "avatar_exists", fmt::format("avatar \"{}\" exists", req.name)));
  // Its name becomes a subject token on NATS: one that cannot be is refused before the import.
  for (const SceneObserver* o : observers_)
    if (auto why = o->refuse_name(req.name)) return peer.send_json(proto::make_error(req.id, "bad_field", *why));
  if (added_ids_.size() + pending_.size() >= kMaxAddedAvatars)
    return peer.send_json(proto::make_error(req.id, "avatar_limit", fmt::format("{} added avatars (limit {})", added_ids_.size(), kMaxAddedAvatars)));
  if (avatars_.size() + pending_.size() >= kMaxAvatarIds)
    return peer.send_json(proto::make_error(req.id, "avatar_limit", fmt::format("{} avatar ids used (limit {})", avatars_.size(), kMaxAvatarIds)));
  AvatarSpec spec;
  spec.name = req.name;
  spec.file = req.builtin ? kBuiltinDemo : *req.file;
  spec.lod = req.lod.value_or(proto::kLodAuto);
  spec.priority = req.priority.value_or(0);
  start_import(peer, req, std::move(spec), nullptr);
}

void SceneEditor::reload(Peer& peer, const proto::ControlRequest& req) {
  AvatarSim* a = nullptr;
  if (refuse_edit(peer, req, &a)) return;
  AvatarSpec spec = a->spec();
  // A start-up avatar names its file by a path of its own: reloads read from --assets only.
  if (spec.file.rfind("builtin:", 0) != 0 && fs::path(spec.file).is_absolute()) {
    const fs::path rel = fs::weakly_canonical(spec.file).lexically_relative(assets_);
    if (assets_.empty() || rel.empty() || *rel.begin() == "..")
      return peer.send_json(proto::make_error(req.id, "outside_assets", fmt::format("avatar \"{}\": its file is not under --assets", req.name)));
    spec.file = rel.string();
  }
  start_import(peer, req, std::move(spec), a);
}

void SceneEditor::start_import(Peer& peer, const proto::ControlRequest& req, AvatarSpec spec, const AvatarSim* old) {
  pending_.insert(spec.name);
  Job job{std::weak_ptr<Peer>(peer.shared_peer()), req.id, spec.name, old};
  boost::asio::post(worker_, [this, job = std::move(job), spec = std::move(spec)]() mutable {
    Imported imported = import(std::move(spec));
    boost::asio::post(io_, [this, job = std::move(job), imported = std::move(imported)]() mutable {
      finish(job, std::move(imported));
    });
  });
}

void SceneEditor::finish(const Job& job, Imported imported) {
  pending_.erase(job.name);
  const auto peer = job.peer.lock();  // gone: the change still happens, nobody hears of it
  auto reply_error = [&](std::string_view code, std::string message) {
    if (peer && !peer->closed()) peer->send_json(proto::make_error(job.request_id, code, message));
  };
  if (!imported) return reply_error(imported.error().code, imported.error().message);
  const bool reloading = job.old != nullptr;
  AvatarSim* current = find(job.name);
  if (reloading && current != job.old)
    return reply_error("unknown_avatar", fmt::format("avatar \"{}\" was removed or reloaded meanwhile", job.name));
  if (!reloading && current) return reply_error("avatar_exists", fmt::format("avatar \"{}\" exists", job.name));
  const auto id = reloading ? job.old->id() : uint32_t(avatars_.size());
  // An instance of an asset already in the table shares its layout, as the scene's own instances do.
  const AvatarSim* like = nullptr;
  for (auto it = avatars_.rbegin(); it != avatars_.rend() && like == nullptr; ++it)
    if (*it && (*it)->instance_of(*imported)) like = it->get();
  auto sim = std::make_unique<AvatarSim>(id, *imported, like);
  AvatarSim& a = *sim;
  std::vector<std::unique_ptr<AvatarSim>> retired;
  if (reloading) {
    retired.push_back(std::move(avatars_[id]));
    avatars_[id] = std::move(sim);
  } else {
    avatars_.push_back(std::move(sim));
    added_ids_.insert(id);
  }
  // Before the reply (a requester may fetch the GLB next) and before the
  // rebind (the UDP channel forgets the old layout's encoder first).
  for (SceneObserver* o : observers_) {
    if (reloading) o->on_avatar_replaced(*retired.back(), a, imported->glb);
    else o->on_avatar_added(a, imported->glb);
  }
  // The reply first: a requester that also subscribes reads it before the event.
  if (peer && !peer->closed()) {
    nlohmann::json reply = proto::make_reply(reloading ? "reloaded" : "added", job.request_id);
    reply["avatar"] = id;
    reply["name"] = a.name();
    reply["joints"] = a.joint_count();
    peer->send_json(reply);
  }
  // Its subscribers move to the new avatar: the event, then its SKELETON, then its frames.
  if (reloading) registry_.rebind(*retired.back(), a, avatar_event("avatar_reloaded", a), udp_);
  publish(std::move(retired));
  // `*` was resolved when a peer subscribed: every peer hears of the new avatar and may subscribe.
  if (!reloading) registry_.send_to_all(avatar_event("avatar_added", a));
}

void SceneEditor::remove(Peer& peer, const proto::ControlRequest& req) {
  AvatarSim* a = nullptr;
  if (refuse_edit(peer, req, &a)) return;
  const uint32_t id = a->id();
  nlohmann::json reply = proto::make_reply("removed", req.id);
  reply["avatar"] = id;
  reply["name"] = a->name();
  // Unsubscribed before the event is queued, so no frame of it can follow the event.
  registry_.drop_avatar(id, avatar_event("avatar_removed", *a));
  for (SceneObserver* o : observers_) o->on_avatar_removed(*a);
  std::vector<std::unique_ptr<AvatarSim>> retired;
  retired.push_back(std::move(avatars_[id]));
  added_ids_.erase(id);
  publish(std::move(retired));
  peer.send_json(reply);
}

}  // namespace posecast::server
