// Blend + pose + guides for one target frame at 1024 x 1024: a 10-layer humanoid puppet, 9 voted
// source frames (the paper's N = 4 window), lattice cells of 12 px. Figures go to docs/benchmarks.md.
#include <benchmark/benchmark.h>

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <random>

#include "../tests/lattice_fixture.hpp"
#include "toonsynth/render.hpp"

namespace toonsynth {
namespace {

constexpr int kSize = 1024, kVoted = 9, kCell = 12;

struct Scene {
  std::unique_ptr<PuppetPoser> poser;
  VotedFrames vote;
  MeshVertices target;
  cv::Size size{kSize, kSize};
};

// Canonical joints (the order of python/toonsynth/canonical.py) of a standing figure in a 1024 x 1024 template.
MeshVertices template_skeleton() {
  MeshVertices j(18, 2);
  j << 512, 560, 512, 420, 512, 280, 512, 170,  // pelvis spine neck head
      432, 300, 400, 440, 390, 570,             // l shoulder elbow wrist
      592, 300, 624, 440, 634, 570,             // r shoulder elbow wrist
      462, 580, 452, 740, 447, 900, 430, 950,   // l hip knee ankle toe
      562, 580, 572, 740, 577, 900, 594, 950;   // r hip knee ankle toe
  return j;
}

// A lattice of roughly `half_width` around the segment a-b, in template space, with its texture.
PuppetLayer limb(const MeshVertices& joints, int a, int b, double half_width, cv::Scalar colour) {
  const Eigen::Vector2d p = joints.row(a).transpose(), q = joints.row(b).transpose();
  const Eigen::Vector2d lo = p.cwiseMin(q) - Eigen::Vector2d::Constant(half_width);
  const Eigen::Vector2d hi = p.cwiseMax(q) + Eigen::Vector2d::Constant(half_width);
  const int nx = int(std::ceil((hi.x() - lo.x()) / kCell)), ny = int(std::ceil((hi.y() - lo.y()) / kCell));
  PuppetLayer layer;
  testing::Lattice grid = testing::lattice(nx, ny, kCell, lo);
  layer.rest = std::move(grid.v);
  layer.triangles = std::move(grid.t);
  layer.attachments = {{a, p}, {b, q}};
  layer.texture = cv::Mat(kSize, kSize, CV_8UC4, cv::Scalar::all(0));
  cv::line(layer.texture, cv::Point(int(p.x()), int(p.y())), cv::Point(int(q.x()), int(q.y())), colour,
           int(1.6 * half_width), cv::LINE_AA);
  // Some texture for the filter to smooth.
  cv::Mat noise(kSize, kSize, CV_8UC4);
  cv::randu(noise, cv::Scalar::all(0), cv::Scalar(60, 60, 60, 0));
  cv::Mat mask;
  cv::extractChannel(layer.texture, mask, 3);
  cv::add(layer.texture, noise, layer.texture, mask);
  return layer;
}

Scene make_scene() {
  const MeshVertices joints = template_skeleton();
  const std::vector<int> parents = {-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16};
  std::vector<PuppetLayer> layers;
  const int bones[10][2] = {{0, 2}, {2, 3}, {4, 5}, {5, 6}, {7, 8}, {8, 9}, {10, 11}, {11, 12}, {14, 15}, {15, 16}};
  const double widths[10] = {90, 60, 32, 28, 32, 28, 40, 34, 40, 34};
  for (int l = 0; l < 10; ++l)
    layers.push_back(limb(joints, bones[l][0], bones[l][1], widths[l], cv::Scalar(40 + 20 * l, 200 - 15 * l, 120, 255)));
  std::vector<LayerJunction> junctions = {{0, 1, {512, 280}, {512, 280}}, {0, 2, {432, 300}, {432, 300}},
                                          {2, 3, {400, 440}, {400, 440}}, {0, 4, {592, 300}, {592, 300}},
                                          {4, 5, {624, 440}, {624, 440}}, {0, 6, {462, 580}, {462, 580}},
                                          {6, 7, {452, 740}, {452, 740}}, {0, 8, {562, 580}, {562, 580}},
                                          {8, 9, {572, 740}, {572, 740}}};
  Scene s;
  s.poser = std::make_unique<PuppetPoser>(layers, junctions, joints, parents);
  std::mt19937 rng(1);
  std::normal_distribution<double> jitter(0.0, 6.0);
  s.vote.weights.assign(kVoted, 1.0 / kVoted);
  s.vote.meshes.resize(10);
  s.vote.residuals.resize(10);
  s.vote.textures.resize(10);
  for (int k = 0; k < kVoted; ++k) {
    MeshVertices src = joints;
    for (int j = 0; j < 18; ++j) src.row(j) += Eigen::RowVector2d(jitter(rng), jitter(rng));
    s.vote.source_joints.push_back(src);
    cv::Mat residual(kSize, kSize, CV_32FC2);
    cv::randu(residual, cv::Scalar::all(-1), cv::Scalar::all(1));
    cv::GaussianBlur(residual, residual, cv::Size(0, 0), 8);
    for (int l = 0; l < 10; ++l) {
      // P_d: the rest mesh, gently bent, carried into the source frame by the layer's bone frame.
      MeshVertices bent = layers[l].rest;
      for (Eigen::Index v = 0; v < bent.rows(); ++v) bent(v, 0) += 4 * std::sin(bent(v, 1) / 40.0 + k);
      s.vote.meshes[l].push_back(s.poser->to_local(l, src).inverse().apply(bent));
      s.vote.residuals[l].push_back(residual);
      s.vote.textures[l].push_back(layers[l].texture);
    }
  }
  s.target = joints;
  for (int j = 0; j < 18; ++j) s.target.row(j) += Eigen::RowVector2d(jitter(rng), jitter(rng));
  return s;
}

Scene& scene() {
  static Scene s = make_scene();
  return s;
}

void BM_TargetGuides(benchmark::State& state) {
  Scene& s = scene();
  GuideOptions options;
  options.size = s.size;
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
    const MeshVertices& rest = s.poser->layer(l).rest;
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
  GuideOptions options;
  options.size = s.size;
  TargetGuides out;
  for (auto _ : state) target_guides(*s.poser, vote, s.target, options, out);
  state.SetLabel("1024x1024, 10 layers, 9 voted frames, crops, P_t sampled from the painted layers");
}
BENCHMARK(BM_TargetGuidesSampled)->Unit(benchmark::kMillisecond)->UseRealTime();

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

void BM_Pose(benchmark::State& state) {
  Scene& s = scene();
  std::vector<MeshVertices> rest;
  for (int l = 0; l < 10; ++l) rest.push_back(s.poser->layer(l).rest);
  for (auto _ : state) benchmark::DoNotOptimize(s.poser->pose(rest, s.target));
}
BENCHMARK(BM_Pose)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_AppearanceGuide(benchmark::State& state) {
  Scene& s = scene();
  GuideOptions options;
  options.size = s.size;
  const TargetGuides g = target_guides(*s.poser, s.vote, s.target, options);
  cv::Mat app;
  for (auto _ : state) appearance_guide(g.render.rgba, g.render.labels, 5.0, app);
}
BENCHMARK(BM_AppearanceGuide)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_PuppetPoserSetup(benchmark::State& state) {
  Scene& s = scene();
  std::vector<PuppetLayer> layers;
  for (int l = 0; l < 10; ++l) layers.push_back(s.poser->layer(l));
  for (auto _ : state)
    benchmark::DoNotOptimize(PuppetPoser(layers, {}, template_skeleton(), {-1, 0, 1, 2, 2, 4, 5, 2, 7, 8, 0, 10, 11, 12, 0, 14, 15, 16}));
}
BENCHMARK(BM_PuppetPoserSetup)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace toonsynth
