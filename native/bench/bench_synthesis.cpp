// Guided synthesis on generated images (a stroke texture on a shaded disc, guides: shading + hard mask),
// EbSynth's defaults; the real-data comparison with EbSynth is scripts/bench_synthesis.
#include <benchmark/benchmark.h>

#include <opencv2/imgproc.hpp>
#include <random>

#include "toonsynth/synthesis.hpp"

using namespace toonsynth;

namespace {

struct Case {
  SynthesisExemplar exemplar;
  std::vector<cv::Mat> target;
};

// Shading of a disc of radius `radius` at `centre` (lit from the top left) and its mask.
void disc(int size, cv::Point2f centre, float radius, cv::Mat& shade, cv::Mat& seg) {
  shade = cv::Mat(size, size, CV_8UC3, cv::Scalar(0, 0, 0));
  seg = cv::Mat(size, size, CV_8U, cv::Scalar(0));
  for (int y = 0; y < size; ++y)
    for (int x = 0; x < size; ++x) {
      const float dx = (x - centre.x) / radius, dy = (y - centre.y) / radius, d2 = dx * dx + dy * dy;
      if (d2 > 1) continue;
      const float nz = std::sqrt(1 - d2), light = std::max(0.f, -0.5f * dx - 0.5f * dy + 0.7f * nz);
      shade.at<cv::Vec3b>(y, x) = cv::Vec3b(cv::saturate_cast<uint8_t>(255 * light), 128 + 127 * dx, 128 + 127 * dy);
      seg.at<uint8_t>(y, x) = 255;
    }
}

Case make_case(int size) {
  Case c;
  cv::Mat shade, seg;
  disc(size, cv::Point2f(size * 0.5f, size * 0.5f), size * 0.35f, shade, seg);
  std::mt19937 rng(1);
  std::uniform_int_distribution<int> u(0, size - 1), uc(-60, 60);
  cv::Mat style(size, size, CV_8UC3);
  for (int y = 0; y < size; ++y)
    for (int x = 0; x < size; ++x) {
      const cv::Vec3b s = shade.at<cv::Vec3b>(y, x);
      style.at<cv::Vec3b>(y, x) = seg.at<uint8_t>(y, x) ? cv::Vec3b(60 + s[0] / 2, 40 + s[0] / 3, 120) : cv::Vec3b(230, 220, 200);
    }
  for (int i = 0; i < size * size / 8; ++i) {
    const cv::Point a(u(rng), u(rng));
    const cv::Vec3b base = style.at<cv::Vec3b>(a);
    cv::line(style, a, a + cv::Point(1, 5), cv::Scalar(base[0] + uc(rng), base[1] + uc(rng), base[2] + uc(rng)), 1);
  }
  c.exemplar = {style, {shade, seg}};
  cv::Mat tshade, tseg, shade2, seg2;
  disc(size, cv::Point2f(size * 0.35f, size * 0.4f), size * 0.25f, tshade, tseg);
  disc(size, cv::Point2f(size * 0.65f, size * 0.62f), size * 0.28f, shade2, seg2);
  shade2.copyTo(tshade, seg2);
  tseg |= seg2;
  c.target = {tshade, tseg};
  return c;
}

void BM_Synthesize(benchmark::State& state) {
  const Case c = make_case(static_cast<int>(state.range(0)));
  SynthesisParams p;
  p.guide_weights = {0.5f, 0.5f};
  p.threads = static_cast<int>(state.range(1));
  for (auto _ : state) benchmark::DoNotOptimize(synthesize({c.exemplar}, c.target, {}, p).image.data);
  state.counters["Mpixel/s"] = benchmark::Counter(static_cast<double>(state.range(0)) * state.range(0) / 1e6,
                                                  benchmark::Counter::kIsIterationInvariantRate);
}

}  // namespace

BENCHMARK(BM_Synthesize)->ArgsProduct({{256, 512}, {1, 0}})->ArgNames({"size", "threads"})->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_Synthesize)->Args({1024, 0})->ArgNames({"size", "threads"})->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(1);
