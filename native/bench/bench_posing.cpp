// Posing the benchmark puppet (puppet_scene.hpp) on a target skeleton, and building its pose systems.
// Figures go to docs/benchmarks.md.
#include <benchmark/benchmark.h>

#include "puppet_scene.hpp"
#include "toonsynth/posing.hpp"

namespace toonsynth::bench {
namespace {

void BM_Pose(benchmark::State& state) {
  Scene& s = scene();
  const std::vector<Points> rest = rest_meshes(s);
  for (auto _ : state) benchmark::DoNotOptimize(s.poser->pose(rest, s.target));
}
BENCHMARK(BM_Pose)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_PuppetPoserSetup(benchmark::State& state) {
  Scene& s = scene();
  std::vector<PuppetLayer> layers;
  for (int l = 0; l < 10; ++l) layers.push_back(s.poser->layer(l));
  for (auto _ : state)
    benchmark::DoNotOptimize(PuppetPoser(layers, {}, template_skeleton(), {-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16}));
}
BENCHMARK(BM_PuppetPoserSetup)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace toonsynth::bench
