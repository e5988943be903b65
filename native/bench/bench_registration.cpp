// Layered ARAP registration (P_d) of a 10-layer puppet at 1024 x 1024 to one exemplar frame
// (per-layer rotation <= 25 deg and stretch <= 5 %, chained, plus a smooth ~5 px elastic warp).
#include <benchmark/benchmark.h>

#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>

#include "toonsynth/registration.hpp"

using namespace toonsynth;

namespace {

struct Bone {
  const char* name;
  int j0, j1, parent;  // canonical joints, parent layer
  double radius;       // canvas fraction
};
// The synthetic figure of tests/testdata/synthetic_puppet.py (canvas fractions, same layers).
const double kJoints[18][2] = {{0.50, 0.53}, {0.50, 0.40}, {0.50, 0.26}, {0.50, 0.13}, {0.42, 0.28}, {0.33, 0.38},
                               {0.26, 0.49}, {0.58, 0.28}, {0.67, 0.38}, {0.74, 0.49}, {0.455, 0.55}, {0.44, 0.72},
                               {0.435, 0.89}, {0.40, 0.92}, {0.545, 0.55}, {0.56, 0.72}, {0.565, 0.89}, {0.60, 0.92}};
const Bone kBones[10] = {{"torso", 0, 2, -1, 0.075},       {"head", 2, 3, 0, 0.062},
                         {"l_upper_arm", 4, 5, 0, 0.030},  {"l_forearm", 5, 6, 2, 0.026},
                         {"r_upper_arm", 7, 8, 0, 0.030},  {"r_forearm", 8, 9, 4, 0.026},
                         {"l_thigh", 10, 11, 0, 0.040},    {"l_shin", 11, 12, 6, 0.032},
                         {"r_thigh", 14, 15, 0, 0.040},    {"r_shin", 15, 16, 8, 0.032}};

struct Scene {
  PreparedPuppet pp;
  std::vector<cv::Mat> frame;
  Points source;
};

Scene make_scene(int size) {
  Puppet p;
  p.height = p.width = size;
  cv::RNG rng(7);
  std::vector<cv::Matx23d> motion(10);
  Scene s;
  s.source = Points::Constant(18, 2, std::numeric_limits<double>::quiet_NaN());
  for (int l = 0; l < 10; ++l) {
    const Bone& b = kBones[l];
    const cv::Point2d a(kJoints[b.j0][0] * size, kJoints[b.j0][1] * size);
    const cv::Point2d e(kJoints[b.j1][0] * size, kJoints[b.j1][1] * size);
    Layer layer;
    layer.name = b.name;
    layer.rgba = cv::Mat(size, size, CV_8UC4, cv::Scalar::all(0));
    cv::line(layer.rgba, a, e, cv::Scalar(120 + 10 * l, 200 - 12 * l, 80, 255),
             static_cast<int>(2 * b.radius * size), cv::LINE_AA);
    for (int y = 0; y < size; ++y)
      for (int x = 0; x < size; ++x) {
        cv::Vec4b& px = layer.rgba.at<cv::Vec4b>(y, x);
        if (px[3] == 0) continue;
        const double t = 0.7 + 0.3 * std::sin(0.11 * x + 0.3 * l) * std::sin(0.09 * y);
        for (int c = 0; c < 3; ++c) px[c] = cv::saturate_cast<uchar>(px[c] * t);
      }
    layer.attachments = {{b.j0, Eigen::Vector2d(a.x, a.y)}, {b.j1, Eigen::Vector2d(e.x, e.y)}};
    if (b.parent >= 0) p.junctions.push_back({b.parent, l, Eigen::Vector2d(a.x, a.y), Eigen::Vector2d(a.x, a.y)});
    // Rotation about the proximal joint (<= 25 deg), 0.95..1.05 stretch, proximal joint carried by the parent.
    const double th = rng.uniform(-25.0, 25.0) * CV_PI / 180, k = rng.uniform(0.95, 1.05);
    const cv::Point2d ax = (e - a) / cv::norm(e - a);
    const cv::Matx22d stretch =
        cv::Matx22d::eye() + (k - 1) * cv::Matx22d(ax.x * ax.x, ax.x * ax.y, ax.x * ax.y, ax.y * ax.y);
    const cv::Matx22d lin = cv::Matx22d(std::cos(th), -std::sin(th), std::sin(th), std::cos(th)) * stretch;
    cv::Point2d a_new = a + cv::Point2d(rng.uniform(-15.0, 15.0), rng.uniform(-15.0, 15.0));
    if (b.parent >= 0) {
      const cv::Vec2d q = motion[b.parent] * cv::Vec3d(a.x, a.y, 1);
      a_new = cv::Point2d(q[0], q[1]);
    }
    const cv::Vec2d la = lin * cv::Vec2d(a.x, a.y);
    motion[l] = cv::Matx23d(lin(0, 0), lin(0, 1), a_new.x - la[0], lin(1, 0), lin(1, 1), a_new.y - la[1]);
    // warpAffine works on pixel indices (centres at integers): shift by half a pixel either side.
    cv::Matx23d m = motion[l];
    m(0, 2) += m(0, 0) * 0.5 + m(0, 1) * 0.5 - 0.5;
    m(1, 2) += m(1, 0) * 0.5 + m(1, 1) * 0.5 - 0.5;
    cv::Mat rigid, frame;
    cv::warpAffine(layer.rgba, rigid, cv::Mat(m), layer.rgba.size());
    // Plus a smooth elastic warp of up to ~5 px, as in the acceptance case (the pushes it takes matter).
    cv::Mat mx(size, size, CV_32F), my(size, size, CV_32F);
    for (int y = 0; y < size; ++y)
      for (int x = 0; x < size; ++x) {
        mx.at<float>(y, x) = static_cast<float>(x - 3.5 * std::sin(2 * CV_PI * (0.8 * x + 0.5 * y) / size + 1.0));
        my.at<float>(y, x) = static_cast<float>(y - 3.5 * std::sin(2 * CV_PI * (0.6 * x - 0.9 * y) / size + 2.0));
      }
    cv::remap(rigid, frame, mx, my, cv::INTER_LINEAR, cv::BORDER_CONSTANT);
    s.frame.push_back(frame);
    for (const Attachment& at : layer.attachments) {
      const cv::Vec2d q = motion[l] * cv::Vec3d(at.point.x(), at.point.y(), 1);
      s.source.row(at.joint) << q[0] + rng.uniform(-6.0, 6.0), q[1] + rng.uniform(-6.0, 6.0);
    }
    p.layers.push_back(layer);
  }
  s.pp = prepare_puppet(p);
  return s;
}

const Scene& scene() {
  static const Scene s = make_scene(1024);
  return s;
}

void BM_PreparePuppet10Layers1024(benchmark::State& state) {
  const Scene& s = scene();
  for (auto _ : state) benchmark::DoNotOptimize(prepare_puppet(s.pp.puppet));
}
BENCHMARK(BM_PreparePuppet10Layers1024)->Unit(benchmark::kMillisecond)->Iterations(3)->UseRealTime();

void BM_RegisterFrame10Layers1024(benchmark::State& state) {
  const Scene& s = scene();
  int pushes = 0, vertices = 0;
  for (const LatticeMesh& m : s.pp.meshes) vertices += static_cast<int>(m.rest.rows());
  for (auto _ : state) {
    FrameRegistration r = register_frame(s.pp, s.frame, {}, s.source, {});
    pushes = r.iterations;
    benchmark::DoNotOptimize(r);
  }
  state.counters["pushes"] = pushes;
  state.counters["vertices"] = vertices;
}
BENCHMARK(BM_RegisterFrame10Layers1024)->Unit(benchmark::kMillisecond)->Iterations(5)->UseRealTime();

}  // namespace
