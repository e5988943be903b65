// Blend + pose + render + guides for one target frame at 1024 x 1024 (puppet_scene.hpp). Figures go to
// docs/benchmarks.md.
#include <benchmark/benchmark.h>

#include "puppet_scene.hpp"
#include "toonsynth/raster.hpp"
#include "toonsynth/target_frame.hpp"

namespace toonsynth::bench {
namespace {

void BM_TargetGuides(benchmark::State& state) {
  Scene& s = scene();
  GuideOptions options = s.guide_options();
  options.mode = static_cast<BlendMode>(state.range(0));
  TargetGuides out;  // reused frame to frame, as a render loop does
  for (auto _ : state) target_guides(*s.poser, s.vote, s.target, options, out);
  state.SetLabel("1024x1024, 10 layers, 9 voted frames, mode " + std::to_string(state.range(0)));
}
BENCHMARK(BM_TargetGuides)->Arg(int(BlendMode::Full))->Arg(int(BlendMode::SkeletonOnly))->Unit(benchmark::kMillisecond)->UseRealTime();

// The pipeline's form: per-layer crops, and P_t sampled from the painted layers (9 exemplar layers per
// layer, each with its composed map) instead of blending rectified texture images.
VotedFrames sampled_vote(const Scene& s) {
  VotedFrames v;
  v.weights = s.vote.weights;
  v.source_joints = s.vote.source_joints;
  v.meshes = s.vote.meshes;
  const int nl = s.poser->num_layers();
  v.residuals.resize(nl);
  v.exemplars.resize(nl);
  for (int l = 0; l < nl; ++l) {
    const Points& rest = s.poser->layer(l).rest;
    const Eigen::RowVector2d lo = rest.colwise().minCoeff(), hi = rest.colwise().maxCoeff();
    const cv::Rect crop = cv::Rect(cv::Point(int(lo.x()) - 2, int(lo.y()) - 2), cv::Point(int(hi.x()) + 3, int(hi.y()) + 3)) &
                          cv::Rect(0, 0, kSize, kSize);
    v.crops.push_back(crop);
    for (int k = 0; k < kVoted; ++k) {
      v.residuals[l].push_back(s.vote.residuals[l][k](crop).clone());
      ExemplarLayer ex;
      ex.map = composed_map(rest, s.poser->layer(l).triangles, s.vote.meshes[l][k], crop, v.residuals[l][k], crop.tl());
      // The painted layer: the template layer drawn by this example's mesh, cut to its pixels' box.
      LayerDraw d;
      d.rest = &rest;
      d.triangles = &s.poser->layer(l).triangles;
      d.posed = s.vote.meshes[l][k];
      d.texture = s.poser->layer(l).texture;
      const RenderResult painted = render_layers({d}, s.size);
      cv::Mat rgba8, alpha;
      painted.rgba.convertTo(rgba8, CV_8UC4, 255.0);
      cv::extractChannel(rgba8, alpha, 3);
      const cv::Rect box = cv::boundingRect(alpha);
      ex.image = rgba8(box).clone();
      ex.origin = box.tl();
      v.exemplars[l].push_back(ex);
    }
  }
  return v;
}

void BM_TargetGuidesSampled(benchmark::State& state) {
  Scene& s = scene();
  static const VotedFrames vote = sampled_vote(s);
  GuideOptions options = s.guide_options();
  TargetGuides out;
  for (auto _ : state) target_guides(*s.poser, vote, s.target, options, out);
  state.SetLabel("1024x1024, 10 layers, 9 voted frames, crops, P_t sampled from the painted layers");
}
BENCHMARK(BM_TargetGuidesSampled)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace toonsynth::bench
