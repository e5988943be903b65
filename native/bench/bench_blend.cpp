// The N-way ARAP blend of every layer of the benchmark puppet (puppet_scene.hpp): 10 layers x 9 voted
// frames. Figures go to docs/benchmarks.md.
#include <benchmark/benchmark.h>

#include "puppet_scene.hpp"
#include "toonsynth/blend.hpp"

namespace toonsynth::bench {
namespace {

void BM_ArapBlendAllLayers(benchmark::State& state) {
  Scene& s = scene();
  for (auto _ : state)
    for (int l = 0; l < 10; ++l) {
      std::vector<Similarity2> to_local;
      for (int k = 0; k < kVoted; ++k) to_local.push_back(s.poser->to_local(l, s.vote.source_joints[k]));
      benchmark::DoNotOptimize(s.poser->solver(l).blend(s.vote.meshes[l], s.vote.weights, to_local));
    }
}
BENCHMARK(BM_ArapBlendAllLayers)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace toonsynth::bench
