// `posecast-client verify` end to end against the posecast-server binary:
// exit 0 when the stream matches the file, 1 when it does not, 2 when there
// is no server. Also the live ASCII renderer's --once frame, and verify --udp
// through the impairment simulator (the server runs with --udp-port 0).
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

namespace {

struct Server {
  pid_t pid = -1;
  unsigned port = 0, udp_port = 0;
  Server() {
    int fds[2];
    EXPECT_EQ(pipe(fds), 0);
    pid = fork();
    if (pid == 0) {
      dup2(fds[1], 1);
      close(fds[0]);
      execl(POSECAST_SERVER_BIN, POSECAST_SERVER_BIN, "--port", "0", "--http-port", "off", "--udp-port", "0", "--demo", "2",
            "--quiet", "--stats", "0.5", (char*)nullptr);
      _exit(127);
    }
    close(fds[1]);
    FILE* out = fdopen(fds[0], "r");
    char line[128] = {};
    EXPECT_NE(fgets(line, sizeof line, out), nullptr);
    EXPECT_EQ(sscanf(line, "listening on 127.0.0.1:%u", &port), 1);
    EXPECT_NE(fgets(line, sizeof line, out), nullptr);
    EXPECT_EQ(sscanf(line, "udp on 127.0.0.1:%u", &udp_port), 1);
    fclose(out);
  }
  ~Server() {
    kill(pid, SIGTERM);
    int status;
    waitpid(pid, &status, 0);
  }
};

struct Result {
  int code;
  std::string out;
};

Result client(const std::string& args) {
  FILE* p = popen((std::string(POSECAST_CLIENT_BIN) + " " + args + " 2>/dev/null").c_str(), "r");
  std::string out;
  char buf[4096];
  for (std::size_t n; (n = fread(buf, 1, sizeof buf, p)) > 0;) out.append(buf, n);
  return {WEXITSTATUS(pclose(p)), out};
}

std::string tmp(const std::string& name) { return (std::filesystem::path(::testing::TempDir()) / name).string(); }

}  // namespace

TEST(VerifyCommand, PassFailAndConnectionError) {
  Server s;
  const std::string demo = tmp("vc_demo.glb"), rig = tmp("vc_rig.glb");
  ASSERT_EQ(client("make-avatar " + demo).code, 0);
  ASSERT_EQ(client("make-avatar --random --joints 10 " + rig).code, 0);
  const std::string port = " --port " + std::to_string(s.port);
  const Result pass = client("verify --frames 30 --json --against " + demo + port);
  EXPECT_EQ(pass.code, 0) << pass.out;
  const auto j = nlohmann::json::parse(pass.out);
  EXPECT_TRUE(j["passed"].get<bool>());
  EXPECT_EQ(j["avatars"].size(), 2u);
  EXPECT_LT(j["avatars"][0]["max_rotation_error_deg"].get<double>(), 0.009);
  EXPECT_EQ(client("verify --frames 10 --encoding MAT43_F32 --space model --against " + demo + port).code, 0);
  EXPECT_EQ(client("verify --frames 10 --against " + rig + port).code, 1);  // not the file the server plays
  EXPECT_EQ(client("verify --frames 10 --port 1").code, 2);                   // nothing listens there
  EXPECT_EQ(client("verify --frames 10 --avatar nobody" + port).code, 2);     // unknown avatar
  EXPECT_EQ(client("verify --encoding TRS_Q --space palette" + port).code, 2);
  const Result ascii = client("render --ascii --once --size 40x20 --file " + demo + port);
  EXPECT_EQ(ascii.code, 0);
  EXPECT_EQ(ascii.out.find('\x1b'), std::string::npos);  // no escape codes when stdout is not a terminal
  EXPECT_GE(std::count(ascii.out.begin(), ascii.out.end(), 'o'), 15);
  const std::string png = tmp("vc_live.png");
  EXPECT_EQ(client("render --png " + png + " --mesh --file " + demo + port).code, 0);
  EXPECT_TRUE(std::filesystem::exists(png));
}

TEST(ClientCommands, WatchInfoAndOfflineRenderFrames) {
  Server s;
  const std::string port = " --port " + std::to_string(s.port);
  const Result watch = client("watch --seconds 2.5 --avatar demo-1 --decompose hips" + port);
  EXPECT_EQ(watch.code, 0);
  EXPECT_NE(watch.out.find("demo-1"), std::string::npos) << watch.out;
  EXPECT_NE(watch.out.find("fps"), std::string::npos) << watch.out;
  EXPECT_NE(watch.out.find("hips"), std::string::npos) << watch.out;  // the decomposed TRS line
  EXPECT_EQ(watch.out.find('\x1b'), std::string::npos);              // not a terminal: no escape codes

  const std::string demo = tmp("cc_demo.glb");
  ASSERT_EQ(client("make-avatar " + demo).code, 0);
  const Result info = client("info " + demo);
  EXPECT_EQ(info.code, 0);
  EXPECT_NE(info.out.find("22 joints, 1 helper nodes"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("\"walk\""), std::string::npos) << info.out;
  EXPECT_EQ(client("info /nonexistent.glb").code, 2);

  const std::string pattern = tmp("cc_frame_%02d.png");
  EXPECT_EQ(client("render " + demo + " --clip wave --png " + pattern + " --frames 3 --size 160x120 --mesh").code, 0);
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(std::filesystem::exists(tmp("cc_frame_0" + std::to_string(i) + ".png"))) << i;
  EXPECT_EQ(client("render " + demo + " --png " + tmp("x.png") + " --frames 2").code, 2);  // --frames needs a pattern
  EXPECT_EQ(client("render " + demo + " --ascii --view sideways").code, 2);
  const Result ascii = client("render " + demo + " --ascii --size 30x16 --view top");
  EXPECT_EQ(ascii.code, 0);
  EXPECT_GE(std::count(ascii.out.begin(), ascii.out.end(), 'o'), 10);
}

// `posecast-client set` end to end (issue 13): exit 0 on ok, 2 on an error
// reply or a malformed --layer; the layers it sets make every frame blended,
// which verify counts instead of comparing, and a plain clip ends that.
TEST(SetCommand, LayersMakeBlendedFramesThatVerifyCounts) {
  Server s;
  const std::string demo = tmp("set_demo.glb");
  ASSERT_EQ(client("make-avatar " + demo).code, 0);
  const std::string at = " --port " + std::to_string(s.port) + " --avatar demo-0";
  const Result ok = client("set" + at + " --layer walk,mask=lower_body --layer wave,weight=1,mask=upper_body --json");
  ASSERT_EQ(ok.code, 0);
  EXPECT_EQ(nlohmann::json::parse(ok.out)["type"], "ok");
  EXPECT_EQ(client("set" + at + " --layer walk,mask=tail").code, 2);        // unknown_mask
  EXPECT_EQ(client("set" + at + " --layer dance").code, 2);                 // unknown_clip
  EXPECT_EQ(client("set" + at + " --layer walk,weight=x").code, 2);         // usage
  EXPECT_EQ(client("set" + at + " --clip walk --layer wave").code, 2);      // usage: one or the other
  EXPECT_EQ(client("set --port " + std::to_string(s.port) + " --avatar nobody --clip walk").code, 2);
  const std::string verify = "verify --port " + std::to_string(s.port) +
                             " --avatar demo-0 --encoding TRS_F32 --frames 20 --json --against " + demo +
                             // What is checked here is blending, not timing: a loaded machine may skip ticks.
                             " --max-gaps 100 --max-tick-skips 100 --max-jitter-mean-ms 1000 --max-jitter-p99-ms 1000";
  Result v = client(verify);
  ASSERT_EQ(v.code, 0) << v.out;
  auto report = nlohmann::json::parse(v.out)["avatars"][0];
  EXPECT_EQ(report["blended_frames"], report["frames"]);
  // Each one compared with the masked blend run locally from the server's `state` (PROTOCOL.md §4).
  EXPECT_EQ(report["blended_checked"], report["frames"]);
  EXPECT_EQ(report["checked"], 0);
  EXPECT_LT(report["max_rotation_error_deg"].get<double>(), 0.001);
  // Over UDP the datagrams carry the flag (PROTOCOL.md §12 byte 7): counted,
  // and no playout between blended frames is compared with the file.
  const std::string verify_udp = "verify --udp --port " + std::to_string(s.port) +
                                 " --avatar demo-0 --frames 20 --timeout 10 --json --against " + demo;
  Result u = client(verify_udp);
  ASSERT_EQ(u.code, 0) << u.out;
  report = nlohmann::json::parse(u.out)["avatars"][0];
  EXPECT_EQ(report["blended_frames"], report["frames"]);
  EXPECT_EQ(report["checked"], 0);
  // Back to one clip: nothing blended, every frame compared with the file.
  ASSERT_EQ(client("set" + at + " --clip walk").code, 0);
  v = client(verify);
  ASSERT_EQ(v.code, 0) << v.out;
  report = nlohmann::json::parse(v.out)["avatars"][0];
  EXPECT_EQ(report["blended_frames"], 0);
  EXPECT_TRUE(report.contains("max_rotation_error_deg"));
  u = client(verify_udp);
  ASSERT_EQ(u.code, 0) << u.out;
  report = nlohmann::json::parse(u.out)["avatars"][0];
  EXPECT_EQ(report["blended_frames"], 0);
  EXPECT_GT(report["checked"].get<int>(), 0);
}

// A crossfade from walk to wave, every frame of it verified against the file
// from the server's recorded mixer state: the blended ones through the local
// anim::Mixer, the rest by sampling. TRS_Q, so within TRS_Q's own bound. ~3 s.
TEST(SetCommand, CrossfadeFramesVerifyAgainstTheFile) {
  Server s;
  const std::string demo = tmp("fade_demo.glb");
  ASSERT_EQ(client("make-avatar " + demo).code, 0);
  const std::string at = " --port " + std::to_string(s.port) + " --avatar demo-1";
  ASSERT_EQ(client("set" + at + " --clip wave --fade 2 --rate 0.5 --ramp 1").code, 0);
  const Result v = client("verify --port " + std::to_string(s.port) + " --avatar demo-1 --frames 45 --json --against " + demo +
                          " --max-gaps 100 --max-tick-skips 100 --max-jitter-mean-ms 1000 --max-jitter-p99-ms 1000");
  ASSERT_EQ(v.code, 0) << v.out;
  const auto report = nlohmann::json::parse(v.out)["avatars"][0];
  EXPECT_GT(report["blended_checked"].get<int>(), 0);  // 2 s of fade: the 45 frames (1.5 s at 30 Hz) are inside it
  EXPECT_EQ(report["blended_checked"], report["blended_frames"]);
  EXPECT_EQ(report["blended_unverified"], 0);
  EXPECT_LT(report["max_rotation_error_deg"].get<double>(), 0.01);
}

// Level of detail with fill (PROTOCOL.md §6): `set --lod 4`, and `verify
// --fill` gets a frame on every tick, three of four interpolated, each
// checked against the interpolation of the exact frames around it, which are
// checked against the file. ~2 s.
TEST(SetCommand, LodFourWithFillVerifiesEveryTick) {
  Server s;
  const std::string demo = tmp("fill_demo.glb");
  ASSERT_EQ(client("make-avatar " + demo).code, 0);
  const std::string port = " --port " + std::to_string(s.port);
  EXPECT_EQ(client("set" + port + " --avatar demo-1 --lod 3").code, 2);  // usage: not one of auto, 1, 2, 4
  ASSERT_EQ(client("set" + port + " --avatar demo-1 --lod 4 --clip walk_forward --root-motion apply").code, 0);
  const Result v = client("verify" + port + " --avatar demo-1 --fill --frames 40 --json --against " + demo +
                          " --max-gaps 100 --max-tick-skips 100 --max-jitter-mean-ms 1000 --max-jitter-p99-ms 1000");
  ASSERT_EQ(v.code, 0) << v.out;
  const auto report = nlohmann::json::parse(v.out)["avatars"][0];
  EXPECT_GE(report["interpolated_frames"].get<int>(), 40 * 3 / 4 - 4);
  EXPECT_GE(report["interpolated_checked"].get<int>(), 40 * 3 / 4 - 8);
  EXPECT_GE(report["checked"].get<int>(), 40 / 4 - 2);
  EXPECT_EQ(report["root_moved_frames"], report["frames"]);
  EXPECT_EQ(report["world_jumps"], 0);
  EXPECT_EQ(client("verify --udp --fill" + port + " --frames 5").code, 2);  // usage: UDP clients interpolate themselves
}

// The demo as datagrams through loss 5 %, 80 ms ± 20 ms, played out by the
// jitter buffer and checked against the same file within the tolerance
// client/playout_check.h derives; about 4 s.
TEST(VerifyUdpCommand, PlaysTheDemoThroughAnImpairedLinkWithinTheDerivedTolerance) {
  Server s;
  ASSERT_NE(s.udp_port, 0u);
  const std::string demo = tmp("uv_demo.glb"), rig = tmp("uv_rig.glb");
  ASSERT_EQ(client("make-avatar " + demo).code, 0);
  ASSERT_EQ(client("make-avatar --random --joints 10 " + rig).code, 0);
  const std::string port = " --port " + std::to_string(s.port);
  // 90 frames per avatar: 3 s at 30 Hz.
  const Result pass = client("verify --udp --impair loss=5%,delay=80ms,jitter=20ms --frames 90 --timeout 10 --json --against " +
                             demo + port);
  ASSERT_EQ(pass.code, 0) << pass.out;
  const auto j = nlohmann::json::parse(pass.out);
  EXPECT_EQ(j["transport"], "udp");
  EXPECT_GT(j["deltas"].get<int>(), j["keyframes"].get<int>());
  ASSERT_EQ(j["avatars"].size(), 2u);
  for (const auto& a : j["avatars"]) {
    EXPECT_GE(a["frames"].get<int>(), 90);
    EXPECT_GT(a["checked"].get<int>(), 100);
    EXPECT_LE(a["worst_error_over_tolerance"].get<double>(), 1.0);
    // A frame waits the buffer's 100 ms (three intervals) less how much later
    // than the least delayed one it came: 0..40 ms with this jitter.
    EXPECT_GE(a["playout_delay_mean_ms"].get<double>(), 60.0);
    EXPECT_LE(a["playout_delay_mean_ms"].get<double>(), 110.0);
  }
  // Another file: the SKELETON does not match it.
  EXPECT_NE(client("verify --udp --frames 10 --timeout 5 --against " + rig + port).code, 0);
  // --impair is checked as an option.
  EXPECT_EQ(client("verify --udp --impair loss=5 --frames 1" + port).code, 2);
  // watch and render play the same datagrams: a line per avatar at the tick
  // rate's fps (one-second windows), a drawn pose.
  const Result watch = client("watch --udp --seconds 2.5" + port);
  ASSERT_EQ(watch.code, 0);
  double fps = 0;
  for (std::size_t at = watch.out.find("demo-1"); at != std::string::npos; at = watch.out.find("demo-1", at + 1))
    fps = std::max(fps, std::strtod(watch.out.c_str() + watch.out.find("fps", at) + 3, nullptr));
  EXPECT_GE(fps, 20.0) << watch.out;  // 30 Hz less a loaded machine's skipped ticks
  EXPECT_NE(watch.out.find("kbit/s udp"), std::string::npos);
  const Result ascii = client("render --udp --ascii --once" + port);
  ASSERT_EQ(ascii.code, 0);
  EXPECT_GE(std::count(ascii.out.begin(), ascii.out.end(), 'o'), 10);
  EXPECT_EQ(client("render --udp --encoding TRS_F32 --ascii --once" + port).code, 2);
}

// A 1 s outage (issue 12) in the middle of a 4 s run, with loss 5 % and
// 80 ms ± 20 ms besides: the playout holds through it and recovers, so the
// stall the outage explains stays under the outage + 3 send intervals (1.1 s,
// verify's own limit, restated here from the issue) and no other stall
// passes 3 intervals; every played pose before and after is within the
// tolerance. About 5 s.
TEST(VerifyUdpCommand, RecoversFromAOneSecondOutage) {
  Server s;
  const std::string demo = tmp("uo_demo.glb");
  ASSERT_EQ(client("make-avatar " + demo).code, 0);
  const Result r = client("verify --udp --avatar demo-0 --impair loss=5%,delay=80ms,jitter=20ms,outage=1.5s+1s,seed=3 "
                          "--frames 90 --timeout 12 --json --against " + demo + " --port " + std::to_string(s.port));
  ASSERT_EQ(r.code, 0) << r.out;
  const auto a = nlohmann::json::parse(r.out)["avatars"][0];
  EXPECT_GE(a["frames"].get<int>(), 90);
  EXPECT_GE(a["lost"].get<int>(), 25);                      // the outage's ~30 frames, and 5 % of the rest
  EXPECT_GT(a["outage_stall_ms"].get<double>(), 500.0);     // it did stall: 1 s less the 2 extrapolated periods
  EXPECT_LE(a["outage_stall_ms"].get<double>(), 1100.0);
  EXPECT_LE(a["longest_stall_ms"].get<double>(), 100.0);
  EXPECT_GT(a["checked"].get<int>(), 200);                  // poses after the outage were checked too
  EXPECT_LE(a["worst_error_over_tolerance"].get<double>(), 1.0);
}
