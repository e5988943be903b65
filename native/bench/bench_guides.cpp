// G_app of a rendered 1024 x 1024 frame of the benchmark puppet (puppet_scene.hpp). Figures go to
// docs/benchmarks.md.
#include <benchmark/benchmark.h>

#include "puppet_scene.hpp"
#include "toonsynth/guides.hpp"
#include "toonsynth/target_frame.hpp"

namespace toonsynth::bench {
namespace {

void BM_AppearanceGuide(benchmark::State& state) {
  Scene& s = scene();
  GuideOptions options = s.guide_options();
  const TargetGuides g = target_guides(*s.poser, s.vote, s.target, options);
  cv::Mat app;
  for (auto _ : state) appearance_guide(g.render.rgba, g.render.labels, 5.0, app);
}
BENCHMARK(BM_AppearanceGuide)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace toonsynth::bench
