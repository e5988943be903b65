// Residual elastic registration: our B-spline FFD on SDFs against the optical-flow-on-SDF baselines (DIS and
// DeepFlow on signed-distance images), on the synthetic blobs of the tests. CPU is process CPU time (all
// threads: OpenCV runs some filters on its own pool), the load-independent measure of work on this
// shared machine; Time is wall time. Each benchmark reports the
// mean endpoint error inside the mask (epe_px, averaged over seeds 1..3) next to the time.
//   build/bench/bench_elastic --benchmark_min_time=0.5
#include <benchmark/benchmark.h>

#include <omp.h>

#include <map>
#include <opencv2/imgproc.hpp>
#include <opencv2/optflow.hpp>
#include <opencv2/video/tracking.hpp>

#include "../tests/elastic_synthetic.hpp"
#include "toonsynth/elastic.hpp"

using namespace toonsynth::elastic;
namespace syn = toonsynth::elastic::synthetic;

namespace {

// Cases are expensive to generate; keep one set per (size, warp width).
const std::vector<syn::Case>& cases(int size, double width) {
  static std::map<std::pair<int, int>, std::vector<syn::Case>> cache;
  auto& v = cache[{size, static_cast<int>(width * 100)}];
  if (v.empty())
    for (unsigned seed = 1; seed <= 3; ++seed) v.push_back(syn::make_case(size, 5, seed, width));
  return v;
}

// The baseline recipe: 8-bit SDF images (4 grey levels per px), flow, zero outside the dilated mask,
// 3x3 median.
cv::Mat sdf8(const cv::Mat& mask) {
  cv::Mat inside, outside, out;
  cv::distanceTransform(mask, inside, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  cv::distanceTransform(255 - mask, outside, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  cv::Mat(outside - inside).convertTo(out, CV_8U, 4, 128);
  return out;
}

cv::Mat flow_baseline(const syn::Case& c, bool deepflow) {
  cv::Ptr<cv::DenseOpticalFlow> of;
  if (deepflow) {
    of = cv::optflow::createOptFlow_DeepFlow();
  } else {
    auto dis = cv::DISOpticalFlow::create(cv::DISOpticalFlow::PRESET_MEDIUM);
    dis->setFinestScale(0);
    of = dis;
  }
  cv::Mat flow, keep;
  of->calc(sdf8(c.template_mask), sdf8(c.rectified_mask), flow);
  cv::dilate(c.template_mask, keep, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(9, 9)));
  cv::Mat out = cv::Mat::zeros(flow.size(), CV_32FC2);
  flow.copyTo(out, keep);
  cv::medianBlur(out, out, 3);
  return out;
}

enum Method { kFfd, kFfdLabels, kDis, kDeepFlow };

cv::Mat field_of(const syn::Case& c, Method method) {
  switch (method) {
    case kFfd: return residual_field(c.template_mask, c.rectified_mask);
    case kFfdLabels: return residual_field(c.template_mask, c.rectified_mask, {}, c.template_labels, c.rectified_labels);
    case kDis: return flow_baseline(c, false);
    case kDeepFlow: return flow_baseline(c, true);
  }
  return {};
}

void run(benchmark::State& state, Method method) {
  const int size = static_cast<int>(state.range(0));
  const auto& cs = cases(size, state.range(1) / 100.0);
  size_t k = 0;
  for (auto _ : state) benchmark::DoNotOptimize(field_of(cs[k++ % cs.size()], method));
  double epe = 0, zero = 0;
  for (const auto& c : cs) {
    epe += syn::mean_epe(field_of(c, method), c.truth, c.template_mask) / cs.size();
    zero += syn::mean_epe(cv::Mat::zeros(c.truth.size(), CV_32FC2), c.truth, c.template_mask) / cs.size();
  }
  state.counters["epe_px"] = epe;
  state.counters["zero_epe_px"] = zero;
}

void BM_ResidualFFD(benchmark::State& s) { run(s, kFfd); }
void BM_ResidualFFDSubLabels(benchmark::State& s) { run(s, kFfdLabels); }
void BM_ResidualDIS(benchmark::State& s) { run(s, kDis); }
void BM_ResidualDeepFlow(benchmark::State& s) { run(s, kDeepFlow); }

// args: crop size, warp width (bump sigma as % of the size)
BENCHMARK(BM_ResidualFFD)->Args({256, 20})->Args({320, 20})->Args({320, 10})->Args({1024, 20})->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime();
BENCHMARK(BM_ResidualFFDSubLabels)->Args({320, 20})->Args({320, 10})->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime();
BENCHMARK(BM_ResidualDIS)->Args({320, 20})->Args({320, 10})->Args({1024, 20})->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime();
BENCHMARK(BM_ResidualDeepFlow)->Args({320, 20})->Args({320, 10})->Args({1024, 20})->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime();

// A 10-layer 1024x1024 puppet frame: layers of typical crop sizes, the whole P_r step (rectify, residual,
// compose, rectified texture) through residual_batch on all cores.
void BM_ResidualBatch10Layers(benchmark::State& state) {
  static std::vector<LayerInput> layers;
  if (layers.empty()) {
    const int sizes[10] = {320, 256, 256, 192, 192, 192, 192, 160, 160, 256};
    for (int l = 0; l < 10; ++l) {
      const syn::Case c = syn::make_case(sizes[l], 5, 20 + l);
      LayerInput in;
      in.template_mask = cv::Mat::zeros(1024, 1024, CV_8U);
      const cv::Rect at(40 + 60 * l, 30 + 50 * l, sizes[l], sizes[l]);
      c.template_mask.copyTo(in.template_mask(at));
      in.map = identity_map(1024, 1024);
      cv::Mat layer;
      cv::dilate(in.template_mask, layer, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(17, 17)));
      in.map.setTo(cv::Scalar(std::nanf(""), std::nanf("")), layer == 0);
      in.frame_layer = cv::Mat::zeros(1024, 1024, CV_8UC4);
      cv::Mat colour(c.rectified_mask.size(), CV_8UC4, cv::Scalar(90, 160, 220, 0));
      cv::insertChannel(c.rectified_mask, colour, 3);
      colour.copyTo(in.frame_layer(at));
      layers.push_back(in);
    }
  }
  for (auto _ : state) benchmark::DoNotOptimize(residual_batch(layers));
  state.counters["threads"] = omp_get_max_threads();
}
BENCHMARK(BM_ResidualBatch10Layers)->Unit(benchmark::kMillisecond)->MeasureProcessCPUTime()->UseRealTime();

}  // namespace
