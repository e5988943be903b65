// Rasterising the benchmark puppet's 10 layers (puppet_scene.hpp), posed on the target skeleton, into a
// 1024 x 1024 frame with their template textures. Figures go to docs/benchmarks.md.
#include <benchmark/benchmark.h>

#include "puppet_scene.hpp"
#include "toonsynth/raster.hpp"

namespace toonsynth::bench {
namespace {

void BM_RenderLayers(benchmark::State& state) {
  Scene& s = scene();
  const std::vector<Points> posed = s.poser->pose(rest_meshes(s), s.target);
  std::vector<LayerDraw> draws;
  for (int l = 0; l < s.poser->num_layers(); ++l) {
    LayerDraw d;
    d.rest = &s.poser->layer(l).rest;
    d.triangles = &s.poser->layer(l).triangles;
    d.posed = posed[l];
    d.texture = s.poser->layer(l).texture;
    d.layer_index = l;
    draws.push_back(std::move(d));
  }
  RenderResult out;  // reused frame to frame, as a render loop does
  for (auto _ : state) render_layers(draws, s.size, out);
  state.SetLabel("1024x1024, 10 layers, template textures");
}
BENCHMARK(BM_RenderLayers)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace toonsynth::bench
