// ControlHandler against a peer with no transport: what it queues for each
// request, checked against PROTOCOL.md §3-4 (reply order, SKELETON only for
// newly subscribed avatars, paged lists, budgets, nothing subscribed once the
// reply closed the peer). Decoding uses proto's own framing, independent of
// the handler.
#include <set>

#include <gtest/gtest.h>

#include "anim/sampling.h"
#include "proto/control.h"
#include "proto/framing.h"
#include "server/control_handler.h"
#include "server/peer.h"
#include "server/scene.h"
#include "server/tick_loop.h"

using namespace posecast;
using namespace posecast::server;

namespace {

// A peer whose writes never complete: everything it is sent stays queued, as
// for a client that never reads, and can be inspected.
class QueuedPeer : public Peer {
 public:
  QueuedPeer(MemoryBudget& budget, const PeerLimits& limits, ServerStats& stats) : Peer(budget, limits, stats) {}
  void close(std::string_view reason) override {
    closed_ = true;
    close_reason = reason;
    subscriptions().release_all();
  }
  bool closed() const override { return closed_; }
  const std::string& name() const override { return name_; }

  // The queued messages, as (type, body), in order.
  std::vector<std::pair<proto::MessageType, std::vector<std::byte>>> drain() {
    std::vector<std::pair<proto::MessageType, std::vector<std::byte>>> out;
    subscriptions().take_batch([&](std::span<const std::byte> b) {
      auto h = proto::read_header(b.first(proto::kHeaderBytes), proto::kMaxBodyBytes);
      EXPECT_TRUE(h);
      if (h && h->type != proto::MessageType::kPose)
        out.emplace_back(h->type, std::vector<std::byte>(b.begin() + proto::kHeaderBytes, b.end()));
    });
    subscriptions().write_done();
    return out;
  }
  std::vector<nlohmann::json> replies() {
    std::vector<nlohmann::json> out;
    for (auto& [type, body] : drain())
      if (type == proto::MessageType::kControl) out.push_back(*proto::parse_reply(proto::control_text(body)));
    return out;
  }
  std::string close_reason;

 private:
  void start_write() override {}
  bool closed_ = false;
  std::string name_ = "queued-peer";
};

struct Handler {
  explicit Handler(int avatars, PeerLimits peer_limits = {}) : limits(peer_limits) {
    auto loaded = load_scene(demo_scene(avatars));
    for (std::size_t i = 0; i < loaded->size(); ++i) sims.push_back(std::make_unique<AvatarSim>(uint32_t(i), (*loaded)[i]));
  }
  std::vector<std::unique_ptr<AvatarSim>> sims;
  CommandQueue commands;
  TickNotifier notifier;
  ServerStats stats;
  MemoryBudget budget;
  PeerLimits limits;
  TickAvatars tick_avatars{{}};  // never started: the tick plays nothing here
  TickLoop tick{tick_avatars, commands, notifier, stats, 30, 1.0};
  ControlHandler control{sims, commands, stats, budget, tick, 1, 1.0};
  QueuedPeer peer{budget, limits, stats};
};

std::size_t count(const std::vector<std::pair<proto::MessageType, std::vector<std::byte>>>& m, proto::MessageType t) {
  return std::size_t(std::count_if(m.begin(), m.end(), [&](const auto& e) { return e.first == t; }));
}

}  // namespace

TEST(ControlHandler, ResubscribingSendsNoSecondSkeletonUnlessAsked) {
  Handler h(3);
  h.control.handle(h.peer, R"({"type":"subscribe","id":1})");
  auto first = h.peer.drain();
  ASSERT_EQ(first.size(), 4u);
  EXPECT_EQ(first[0].first, proto::MessageType::kControl) << "the reply comes before the SKELETONs";
  EXPECT_EQ(count(first, proto::MessageType::kSkeleton), 3u);
  h.control.handle(h.peer, R"({"type":"subscribe","id":2,"rate_divisor":2})");
  auto again = h.peer.drain();
  EXPECT_EQ(count(again, proto::MessageType::kControl), 1u);
  EXPECT_EQ(count(again, proto::MessageType::kSkeleton), 0u) << "§3: SKELETONs only for newly subscribed avatars";
  h.control.handle(h.peer, R"({"type":"subscribe","id":3,"avatars":["demo-1"],"resend_skeleton":true})");
  EXPECT_EQ(count(h.peer.drain(), proto::MessageType::kSkeleton), 1u);
  h.control.handle(h.peer, R"({"type":"subscribe","id":4,"avatars":"demo-2","encoding":"MAT43_F32"})");
  EXPECT_EQ(count(h.peer.drain(), proto::MessageType::kSkeleton), 0u) << "another encoding, the same skeleton";
  EXPECT_EQ(h.peer.subscriptions().subscription_count(), 3u);
}

TEST(ControlHandler, NothingIsSubscribedWhenTheReplyClosesThePeer) {
  Handler h(2);
  // 64 unanswered requests fill the reply queue; the subscribe reply overflows it.
  for (std::size_t i = 0; i < kMaxQueuedReplies; ++i) h.control.handle(h.peer, R"({"type":"stats"})");
  ASSERT_FALSE(h.peer.closed());
  h.control.handle(h.peer, R"({"type":"subscribe"})");
  ASSERT_TRUE(h.peer.closed());
  EXPECT_NE(h.peer.close_reason.find("reply queue"), std::string::npos);
  EXPECT_EQ(h.peer.subscriptions().subscription_count(), 0u);
  for (const auto& a : h.sims)
    for (std::size_t k = 0; k < kStreamKinds; ++k)
      EXPECT_EQ(a->stream(StreamKind(k)).subscribers.load(), 0u) << "a stream encoded for nobody";
}

TEST(ControlHandler, ListIsPagedAndEveryAvatarIsListedOnce) {
  Handler h(1500);  // about 150 bytes an avatar: several pages
  std::set<uint32_t> ids;
  uint32_t offset = 0, pages = 0;
  for (;;) {
    h.control.handle(h.peer, R"({"type":"list","id":9,"offset":)" + std::to_string(offset) + "}");
    auto r = h.peer.replies();
    ASSERT_EQ(r.size(), 1u);
    ASSERT_EQ(r[0]["type"], "avatars");
    EXPECT_EQ(r[0]["id"], 9);
    EXPECT_EQ(r[0]["total"], 1500);
    EXPECT_LE(r[0].dump().size(), proto::kMaxControlBytes) << "a page fits the request-size limit too";
    for (const auto& a : r[0]["avatars"]) EXPECT_TRUE(ids.insert(a["id"].get<uint32_t>()).second);
    ++pages;
    if (r[0]["next"].is_null()) break;
    offset = r[0]["next"].get<uint32_t>();
  }
  EXPECT_EQ(ids.size(), 1500u);
  EXPECT_GE(pages, 3u);
}

TEST(ControlHandler, ASubscribedReplyOver64KiBIsSent) {
  // 13,000 ids take more than 65,536 bytes of JSON: the old limit dropped the reply silently.
  PeerLimits roomy;
  roomy.client_budget_bytes = std::size_t(256) << 20;
  Handler h(13000, roomy);
  h.control.handle(h.peer, R"({"type":"subscribe","id":5,"rate_divisor":240})");
  auto r = h.peer.replies();
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0]["type"], "subscribed");
  EXPECT_EQ(r[0]["avatars"].size(), 13000u);
  EXPECT_GT(r[0].dump().size(), proto::kMaxControlBytes);
}

TEST(ControlHandler, SubscriptionsPastABudgetAreRefusedWithAnError) {
  PeerLimits tight;
  tight.client_budget_bytes = kMinClientBudgetBytes;  // 256 KiB: far from 2,000 SKELETONs
  Handler h(2000, tight);
  h.control.handle(h.peer, R"({"type":"subscribe","id":6})");
  auto r = h.peer.replies();
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0]["code"], "client_budget");
  EXPECT_EQ(r[0]["id"], 6);
  EXPECT_EQ(h.peer.subscriptions().subscription_count(), 0u) << "all or nothing";
  EXPECT_FALSE(h.peer.closed());
  // The server-wide budget: another peer already holds nearly all of it.
  h.budget.limit = h.budget.used + 1000;
  h.control.handle(h.peer, R"({"type":"subscribe","id":7,"avatars":"demo-0"})");
  r = h.peer.replies();
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0]["code"], "memory_budget");
}

TEST(ControlHandler, SetLayersResolvesClipsMasksAndAdditiveClips) {
  Handler h(1);
  h.control.handle(h.peer, R"({"type":"set","id":1,"avatar":"demo-0","fade":0.5,"layers":[
      {"clip":"walk","mask":"lower_body"},{"clip":"wave","weight":2,"mask":"upper_body","additive":true}]})");
  auto r = h.peer.replies();
  ASSERT_EQ(r.size(), 1u);
  EXPECT_EQ(r[0]["type"], "ok");
  auto c = h.commands.pop();
  ASSERT_TRUE(c);
  AvatarSim& a = *h.sims[0];
  EXPECT_TRUE(c->set_layers);
  ASSERT_EQ(c->layer_count, 2);
  EXPECT_EQ(c->fade, 0.5);
  EXPECT_EQ(c->layers[0].clip, a.clip(0));
  EXPECT_FALSE(c->layers[0].additive);
  EXPECT_EQ(a.masks()[c->layers[0].mask].name, "lower_body");
  EXPECT_EQ(c->layers[1].clip_index, 1);
  EXPECT_EQ(c->layers[1].weight, 2.0f);
  EXPECT_TRUE(c->layers[1].additive);
  EXPECT_EQ(a.masks()[c->layers[1].mask].name, "upper_body");
  // The additive wave is made against its own first frame: at t = 0 every
  // node's delta is the identity (closed form), and it is built only once.
  const anim::Clip* additive = c->layers[1].clip;
  ASSERT_NE(additive, a.clip(1));
  EXPECT_EQ(a.additive_clip(1), additive);
  anim::SamplingContext ctx(additive->node_count());
  std::vector<anim::Transform> delta(additive->node_count());
  ASSERT_TRUE((anim::SamplingJob{.clip = additive, .time = 0, .context = &ctx, .output = delta}).Run());
  for (const anim::Transform& d : delta) {
    EXPECT_NEAR(std::fabs(d.rotation.w), 1.0f, 1e-6f);
    EXPECT_NEAR(anim::length(d.translation), 0.0f, 1e-6f);
    EXPECT_NEAR(d.scale.x, 1.0f, 1e-6f);
  }
  // list reports the requested layers, the masks and whether frames are blended.
  h.control.handle(h.peer, R"({"type":"list"})");
  r = h.peer.replies();
  ASSERT_EQ(r.size(), 1u);
  const auto& entry = r[0]["avatars"][0];
  EXPECT_EQ(entry["masks"], nlohmann::json({"lower_body", "upper_body"}));
  ASSERT_EQ(entry["layers"].size(), 2u);
  EXPECT_EQ(entry["layers"][1], nlohmann::json({{"clip", 1}, {"weight", 2.0}, {"mask", "upper_body"}, {"additive", true}}));
  EXPECT_EQ(entry["layers"][0]["mask"], "lower_body");
  EXPECT_EQ(entry["blended"], false);  // the tick has not applied the command yet
}

TEST(ControlHandler, SetWithAnUnknownMaskOrClipQueuesNothing) {
  Handler h(1);
  h.control.handle(h.peer, R"({"type":"set","id":4,"avatar":"demo-0","layers":[{"clip":"walk","mask":"tail"}]})");
  h.control.handle(h.peer, R"({"type":"set","id":5,"avatar":"demo-0","layers":[{"clip":"walk"},{"clip":"dance"}]})");
  auto r = h.peer.replies();
  ASSERT_EQ(r.size(), 2u);
  EXPECT_EQ(r[0]["code"], "unknown_mask");
  EXPECT_EQ(r[0]["id"], 4);
  EXPECT_EQ(r[1]["code"], "unknown_clip");
  EXPECT_FALSE(h.commands.pop());
  // The list still shows the scene's clip as the one layer.
  h.control.handle(h.peer, R"({"type":"list"})");
  r = h.peer.replies();
  EXPECT_EQ(r[0]["avatars"][0]["layers"], nlohmann::json::parse(R"([{"clip":0,"weight":1.0,"mask":null,"additive":false}])"));
}
