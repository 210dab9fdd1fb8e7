// Root motion cost per tick (issue 13 item 3) on the demo avatar playing
// walk_forward at 30 Hz, against the tick's pose work in the same run:
//  BM_Mixer_Pose:           advance + evaluate (what every avatar pays today);
//  BM_Mixer_PoseRootMotion: the same + Mixer::root_motion + make_in_place
//                           (what root_motion apply adds);
//  BM_RootMotionJob:        one layer's delta alone, inside a loop and
//                           across a wrap (whole loops unrolled).
#include <benchmark/benchmark.h>

#include "anim/gltf_import.h"
#include "anim/mixer.h"
#include "anim/rig_document.h"
#include "anim/root_motion.h"

using namespace posecast;

namespace {

constexpr double kDt = 1.0 / 30;

const anim::SkinAsset& demo() {
  static const anim::GltfAsset a = *anim::import_gltf_memory(anim::write_glb(anim::make_demo_humanoid()), "demo.glb");
  return a.skins[0];
}

void run_ticks(benchmark::State& state, bool root_motion) {
  const anim::SkinAsset& s = demo();
  anim::Mixer m(s.skeleton.node_count(), s.skeleton.rest_pose);
  anim::MixerScratch scratch(s.skeleton.node_count());
  std::vector<anim::Transform> locals(s.skeleton.node_count());
  const anim::MixerLayer layer[] = {{.clip = &s.clips[2], .clip_index = 2}};
  (void)m.play(layer, 0);
  const int root = anim::root_motion_node(s.skeleton);
  anim::PlanarMotion world;
  for (auto _ : state) {
    m.advance(kDt);
    (void)m.evaluate(locals, scratch);
    if (root_motion) {
      anim::PlanarMotion d;
      (void)m.root_motion(root, d);
      world = anim::compose(world, d);
      locals[std::size_t(root)] = anim::make_in_place(locals[std::size_t(root)]);
    }
    benchmark::DoNotOptimize(locals.data());
    benchmark::DoNotOptimize(world);
  }
}

void BM_Mixer_Pose(benchmark::State& state) { run_ticks(state, false); }
void BM_Mixer_PoseRootMotion(benchmark::State& state) { run_ticks(state, true); }

// Arg 0: from 0.30 to 0.333 s (one loop); 1: from 0.98 to 1.013 s (a wrap).
void BM_RootMotionJob(benchmark::State& state) {
  const anim::Clip& c = demo().clips[2];
  const int root = anim::root_motion_node(demo().skeleton);
  const double from = state.range(0) ? 0.98 : 0.30;
  anim::PlanarMotion d;
  for (auto _ : state) {
    (void)anim::RootMotionJob{.clip = &c, .root = root, .from = from, .to = from + kDt, .output = &d}.Run();
    benchmark::DoNotOptimize(d);
  }
}

}  // namespace

BENCHMARK(BM_Mixer_Pose);
BENCHMARK(BM_Mixer_PoseRootMotion);
BENCHMARK(BM_RootMotionJob)->Arg(0)->Arg(1)->ArgName("wrap");

BENCHMARK_MAIN();
