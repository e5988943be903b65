#include "toonsynth/rectified_synthesis.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <exception>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

namespace toonsynth {
namespace {

// Background kept around a layer in the frame it is synthesised in: patches at its outline find
// exemplar patches that show the background too, and a blended outline may pass the heaviest frame's.
constexpr int kMargin = 8;

std::invalid_argument bad(const std::string& name, const std::string& what) {
  return std::invalid_argument(name + ": " + what);
}

cv::Mat as_float_rgba(const cv::Mat& rgba) {
  if (rgba.depth() == CV_32F) return rgba;
  cv::Mat out;
  rgba.convertTo(out, CV_32F, 1.0 / 255.0);
  return out;
}

// 8-bit straight RGBA with the colour of fully transparent pixels zeroed (painted files keep any colour
// there; the synthesis must not copy it into a soft outline).
cv::Mat style_of(const cv::Mat& rgba) {
  cv::Mat out;
  if (rgba.depth() == CV_8U) out = rgba.clone();
  else rgba.convertTo(out, CV_8U, 255.0);
  for (int r = 0; r < out.rows; ++r)
    for (cv::Vec4b *p = out.ptr<cv::Vec4b>(r), *e = p + out.cols; p != e; ++p)
      if ((*p)[3] == 0) *p = cv::Vec4b(0, 0, 0, 0);
  return out;
}

// Labels of one layer's image: label_id(layer, sub-label) where alpha >= 0.5, as composite_layers
// labels a frame.
cv::Mat layer_labels(const cv::Mat& rgba_f32, const cv::Mat& sublabels, int layer) {
  cv::Mat labels(rgba_f32.size(), CV_32SC1, cv::Scalar(0));
  for (int r = 0; r < labels.rows; ++r) {
    const cv::Vec4f* p = rgba_f32.ptr<cv::Vec4f>(r);
    const uchar* s = sublabels.empty() ? nullptr : sublabels.ptr<uchar>(r);
    int* l = labels.ptr<int>(r);
    for (int c = 0; c < labels.cols; ++c)
      if (p[c][3] >= 0.5f) l[c] = label_id(layer, s ? std::min<int>(s[c], 14) : 0);
  }
  return labels;
}

cv::Mat appearance_rgb8(const cv::Mat& rgba_f32, const cv::Mat& labels, double sigma_space) {
  cv::Mat app, rgb;
  appearance_guide(rgba_f32, labels, sigma_space, app);
  cv::cvtColor(app, rgb, cv::COLOR_RGBA2RGB);
  rgb.convertTo(rgb, CV_8U, 255.0);
  return rgb;
}

// `top` over `bottom`, straight float RGBA of one size.
cv::Mat over(const cv::Mat& top, const cv::Mat& bottom) {
  cv::Mat out(top.size(), CV_32FC4);
  for (int r = 0; r < out.rows; ++r) {
    const cv::Vec4f *t = top.ptr<cv::Vec4f>(r), *b = bottom.ptr<cv::Vec4f>(r);
    cv::Vec4f* o = out.ptr<cv::Vec4f>(r);
    for (int c = 0; c < out.cols; ++c) {
      const float keep = b[c][3] * (1.f - t[c][3]), a = t[c][3] + keep;
      o[c] = cv::Vec4f(0, 0, 0, a);
      if (a > 0)
        for (int k = 0; k < 3; ++k) o[c][k] = (t[c][k] * t[c][3] + b[c][k] * keep) / a;
    }
  }
  return out;
}

bool has_paint(const ExemplarLayer& ex) {
  if (ex.image.empty()) return false;
  if (!ex.painted_sum.empty()) return ex.painted_sum.at<int>(ex.painted_sum.rows - 1, ex.painted_sum.cols - 1) > 0;
  cv::Mat alpha;
  cv::extractChannel(ex.image, alpha, 3);
  return cv::countNonZero(alpha) > 0;
}

uint64_t layer_seed(uint64_t seed, int layer) {
  uint64_t z = seed + 0x9E3779B97F4A7C15ull * uint64_t(layer + 1);  // splitmix64 step
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

// The frame's one draw in [0, 1) (its seed's own stream, apart from every layer's).
double frame_draw(uint64_t seed) { return double(layer_seed(seed, -1) >> 11) * 0x1.0p-53; }

// Steps 1-3 of synthesize_rectified for layer l: `out` becomes the synthesised layer as a painted layer
// of frame h it was synthesised in (draw_paint_frame; -1 when none painted it).
void synthesise_layer(const PuppetPoser& poser, const VotedFrames& vote, const std::vector<double>& w, int l,
                      const GuideOptions& options, const SynthesisParams& params, double u, const Progress& progress,
                      ExemplarLayer& out, int& frame) {
  const int ne = static_cast<int>(vote.weights.size());
  const PuppetLayer& layer = poser.layer(l);
  std::vector<bool> painted(ne);
  for (int k = 0; k < ne; ++k) painted[k] = has_paint(vote.exemplars[l][k]);
  const int h = draw_paint_frame(w, painted, options.sigma_space, u);
  if (h < 0) return;
  const ExemplarLayer& home = vote.exemplars[l][h];
  const cv::Rect box(home.origin - cv::Point(kMargin, kMargin), home.image.size() + cv::Size(2 * kMargin, 2 * kMargin));

  // 1. The target layer's blended texture in frame h's pixels (box-local): h's P_d and P_r, the voted
  //    painted layers sampled through their own maps, as target_guides renders them.
  LayerDraw at_home;
  at_home.rest = &layer.rest;
  at_home.triangles = &layer.triangles;
  at_home.posed = vote.meshes[l][h];
  at_home.posed.col(0).array() -= box.x;
  at_home.posed.col(1).array() -= box.y;
  if (!vote.residuals.empty()) at_home.residual = vote.residuals[l][h];
  at_home.residual_origin = vote.crops[l].tl();
  at_home.grid = vote.crops[l];
  at_home.layer_index = l;
  for (int k = 0; k < ne; ++k)
    if (w[k] > 0) {
      at_home.exemplars.push_back(&vote.exemplars[l][k]);
      at_home.exemplar_weights.push_back(w[k]);
    }
  const RenderResult target = render_layers({at_home}, box.size());
  cv::Mat mask;
  cv::extractChannel(target.rgba, mask, 3);
  mask = mask > 0;
  if (cv::countNonZero(mask) == 0) return;

  // 2. Guided synthesis of this layer alone from frame h's own pixels of it. Only h: with every voted
  //    frame in the atlas the uniformity term spreads the patches over frames painted afresh, whose tints
  //    and grain differ, and the vote of such a mix is a blur (first, finer-grained Pepper case: colour error
  //    0.0165 with both voted frames, 0.0038 with the heaviest alone; detail 0.44 vs 0.75 of the answer's).
  cv::Mat rgba, sub;
  cv::copyMakeBorder(as_float_rgba(home.image), rgba, kMargin, kMargin, kMargin, kMargin, cv::BORDER_CONSTANT, cv::Scalar::all(0));
  if (!home.sublabels.empty())
    cv::copyMakeBorder(home.sublabels, sub, kMargin, kMargin, kMargin, kMargin, cv::BORDER_CONSTANT, cv::Scalar(0));
  const cv::Mat labels = layer_labels(rgba, sub, l);
  const SynthesisExemplar exemplar{style_of(rgba), {segmentation_guide(labels), appearance_rgb8(rgba, labels, options.sigma_space)}};
  SynthesisParams p = params;
  p.seed = layer_seed(params.seed, l);
  // The uniformity term measures occupancy against every source pixel, and a layer's crop is mostly
  // background that no patch inside the layer may use: measured against the painted pixels instead, its
  // ideal is about one patch per painted pixel (detail 0.75 -> 0.88 of the answer's there).
  p.uniformity = float(params.uniformity * cv::countNonZero(labels) / double(labels.total()));
  // The target is laid out as frame h's pixels: start from each pixel's own place there. A random start
  // re-arranged thin flat parts, and the vote of such a mix averaged their grain away (leg_top_r kept 0.41
  // of the answer's detail, 0.65 even with a vote of frame h alone).
  p.start_in_place = true;
  // G_app of the target: frame h's own paint where h painted the layer, the blend of the voted frames only
  // where the blended shape reaches past it. With the blend everywhere, a frame drawn against the vote (B,
  // 0.35) re-arranged its patches to follow the others' wash and lost grain (thighs 0.83 of the answer's
  // detail, against 0.99 with this guide).
  const SynthesisResult syn = synthesize(
      {exemplar}, {segmentation_guide(target.labels), appearance_rgb8(over(rgba, target.rgba), target.labels, options.sigma_space)},
      mask, p, progress);

  // 3. The synthesised layer as a painted layer of frame h: same map, its sub-labels re-cut to the box.
  out.image = syn.image;
  out.origin = box.tl();
  out.map = home.map;
  if (!home.sublabels.empty())
    cv::copyMakeBorder(home.sublabels, out.sublabels, kMargin, kMargin, kMargin, kMargin, cv::BORDER_CONSTANT, cv::Scalar(0));
  frame = h;
}

}  // namespace

int draw_paint_frame(const std::vector<double>& weights, const std::vector<bool>& painted, double sigma_space, double u) {
  std::vector<int> frames;
  for (size_t k = 0; k < weights.size() && k < painted.size(); ++k)
    if (weights[k] > 0 && painted[k]) frames.push_back(int(k));
  if (frames.empty()) return -1;
  int heaviest = frames[0];
  for (int k : frames)
    if (weights[k] > weights[heaviest]) heaviest = k;
  if (!(sigma_space > 0) || frames.size() == 1) return heaviest;
  // In logs: a small sigma_space raises the weights to a large power.
  const double power = kAppearanceSigmaSpace / sigma_space;
  std::vector<double> odds;
  double total = 0;
  for (int k : frames) total += odds.emplace_back(std::exp(power * (std::log(weights[k]) - std::log(weights[heaviest]))));
  double cumulative = 0;
  for (size_t i = 0; i < frames.size(); ++i) {
    cumulative += odds[i] / total;
    if (u < cumulative) return frames[i];
  }
  return frames.back();
}

RectifiedSynthesisResult synthesize_rectified(const PuppetPoser& poser, const VotedFrames& vote,
                                              const TargetGuides& guides, const GuideOptions& options,
                                              const SynthesisParams& params, const Progress& progress) {
  const int nl = poser.num_layers();
  const int ne = static_cast<int>(vote.weights.size());
  if (ne == 0) throw bad("vote", "empty vote (no source frames for this target frame)");
  if (int(vote.exemplars.size()) != nl)
    throw bad("vote.exemplars", "rectified synthesis needs the painted layers of every voted frame, per layer");
  if (int(vote.crops.size()) != nl) throw bad("vote.crops", "rectified synthesis needs one layer crop per layer");
  if (int(vote.meshes.size()) != nl) throw bad("vote.meshes", "needs one list of meshes per layer");
  if (!vote.residuals.empty() && int(vote.residuals.size()) != nl) throw bad("vote.residuals", "needs one list per layer");
  if (int(guides.posed.size()) != nl || int(guides.rois.size()) != nl || int(guides.residuals.size()) != nl)
    throw bad("guides", "must be target_guides' result for this puppet and vote (Full mode)");
  if (options.size.width <= 0 || options.size.height <= 0) throw bad("size", "output size must be positive");
  for (int l = 0; l < nl; ++l) {
    const std::string name = "vote.exemplars[" + std::to_string(l) + "]";
    if (int(vote.exemplars[l].size()) != ne) throw bad(name, "needs one painted layer per voted frame");
    if (int(vote.meshes[l].size()) != ne) throw bad("vote.meshes[" + std::to_string(l) + "]", "needs one mesh per voted frame");
    if (!vote.residuals.empty() && int(vote.residuals[l].size()) != ne)
      throw bad("vote.residuals[" + std::to_string(l) + "]", "needs one field per voted frame");
    if (guides.rois[l] != vote.crops[l]) throw bad("guides", "rois differ from vote.crops (not this vote's target_guides)");
    for (const ExemplarLayer& ex : vote.exemplars[l])
      if (ex.map.type() != CV_32FC2 || ex.map.size() != vote.crops[l].size())
        throw bad(name + ".map", "maps must be float32 (H, W, 2) of the layer crop's size");
  }
  std::vector<int> order = options.draw_order;
  if (order.empty())
    for (int l = 0; l < nl; ++l) order.push_back(l);
  if (int(order.size()) != nl) throw bad("draw_order", "must list every layer once");
  auto weights_of = [&](int l) -> const std::vector<double>& {
    return vote.layer_weights.empty() ? vote.weights : vote.layer_weights[l];
  };

  RectifiedSynthesisResult result;
  result.rectified_frame.assign(nl, -1);
  std::vector<ExemplarLayer> synthesised(nl);
  // Layers in parallel, largest first (each synthesis alone is serial inside the region; results do not
  // depend on the thread count); the first error (a cancel included) is rethrown after the loop.
  std::vector<std::pair<double, int>> by_size;
  for (int l = 0; l < nl; ++l) by_size.push_back({-double(vote.crops[l].area()), l});
  std::sort(by_size.begin(), by_size.end());
  // Workers must not report: they get no progress, and a cancel is seen between layers (each takes well
  // under a second), then rethrown below.
  const Progress worker_progress;
  const double u = frame_draw(params.seed);
  std::exception_ptr error;
#pragma omp parallel for schedule(dynamic)
  for (int n = 0; n < nl; ++n) {
    const int l = by_size[n].second;
    try {
      if (!error && !progress.cancelled())
        synthesise_layer(poser, vote, weights_of(l), l, options, params, u, worker_progress, synthesised[l],
                         result.rectified_frame[l]);
    } catch (...) {
#pragma omp critical
      if (!error) error = std::current_exception();
    }
  }
  if (error) std::rethrow_exception(error);
  progress.report(0.9);
  progress.throw_if_cancelled();


  std::vector<LayerDraw> draws;
  for (int l : order) {
    if (l < 0 || l >= nl) throw bad("draw_order", "must list every layer once");
    if (result.rectified_frame[l] < 0) continue;
    LayerDraw d;
    d.rest = &poser.layer(l).rest;
    d.triangles = &poser.layer(l).triangles;
    d.posed = guides.posed[l];
    d.residual = guides.residuals[l];
    d.residual_origin = guides.rois[l].tl();
    d.grid = guides.rois[l];
    d.layer_index = l;
    d.exemplars = {&synthesised[l]};
    d.exemplar_weights = {1.0};
    draws.push_back(std::move(d));
  }
  RenderResult frame;
  if (draws.empty()) {
    frame.rgba = cv::Mat(options.size, CV_32FC4, cv::Scalar::all(0));
    frame.labels = cv::Mat(options.size, CV_32SC1, cv::Scalar(0));
  } else {
    render_layers(draws, options.size, frame);
  }
  frame.rgba.convertTo(result.image, CV_8U, 255.0);
  result.labels = frame.labels;
  progress.report(1.0);
  return result;
}

}  // namespace toonsynth
