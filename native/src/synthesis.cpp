// Guided appearance synthesis: input checks, the image pyramid, the coarse-to-fine loop and voting.
// The search itself is in synthesis_search.cpp.
#include "toonsynth/synthesis.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

#include "synthesis_internal.hpp"

namespace toonsynth {

using synth::Feat;
using synth::Level;
using synth::Match;

namespace {

std::string size_str(const cv::Mat& m) { return std::to_string(m.cols) + "x" + std::to_string(m.rows); }

void check_image(const cv::Mat& m, const std::string& name) {
  if (m.empty()) throw std::invalid_argument(name + ": empty image");
  if (m.depth() != CV_8U && m.depth() != CV_16U && m.depth() != CV_32F)
    throw std::invalid_argument(name + ": unsupported depth (use 8-bit, 16-bit or 32-bit float)");
  if (m.channels() < 1 || m.channels() > 4)
    throw std::invalid_argument(name + ": expected 1 to 4 channels, got " + std::to_string(m.channels()));
}

// Scale to 8-bit units, the unit EbSynth's uniformity weight and stop threshold are defined in.
double unit_scale(int depth) { return depth == CV_8U ? 1.0 : depth == CV_16U ? 255.0 / 65535.0 : 255.0; }

void validate(const std::vector<SynthesisExemplar>& exemplars, const std::vector<cv::Mat>& target_guides,
              const cv::Mat& mask, const SynthesisParams& p) {
  if (p.patch_size < 3 || p.patch_size % 2 == 0)
    throw std::invalid_argument("patch_size: must be odd and at least 3, got " + std::to_string(p.patch_size));
  if (p.pyramid_levels == 0 || p.pyramid_levels < -1)
    throw std::invalid_argument("pyramid_levels: must be -1 (automatic) or at least 1, got " + std::to_string(p.pyramid_levels));
  if (p.search_vote_iters < 0 || p.patchmatch_iters < 0)
    throw std::invalid_argument("search_vote_iters, patchmatch_iters: must not be negative");
  if (p.stop_threshold < 0) throw std::invalid_argument("stop_threshold: must not be negative");
  if (p.threads < 0) throw std::invalid_argument("threads: must not be negative (0 = all cores)");
  if (!(p.uniformity >= 0) || !std::isfinite(p.uniformity))
    throw std::invalid_argument("uniformity: must be a finite number >= 0");
  if (!(p.style_weight >= 0) || !std::isfinite(p.style_weight))
    throw std::invalid_argument("style_weight: must be a finite number >= 0");
  if (target_guides.empty()) throw std::invalid_argument("target_guides: at least one guide is required, got none");
  if (!p.guide_weights.empty() && p.guide_weights.size() != target_guides.size())
    throw std::invalid_argument("guide_weights: " + std::to_string(p.guide_weights.size()) + " weights for " +
                                std::to_string(target_guides.size()) + " guides");
  for (float w : p.guide_weights)
    if (!(w >= 0) || !std::isfinite(w)) throw std::invalid_argument("guide_weights: every weight must be a finite number >= 0");
  if (exemplars.empty()) throw std::invalid_argument("exemplars: at least one exemplar is required");
  if (p.start_in_place && exemplars[0].style.size() != target_guides[0].size())
    throw std::invalid_argument("start_in_place: exemplars[0] is " + size_str(exemplars[0].style) + ", the target " +
                                size_str(target_guides[0]) + " (they must share a layout)");

  for (size_t g = 0; g < target_guides.size(); ++g) {
    const std::string name = "target_guides[" + std::to_string(g) + "]";
    check_image(target_guides[g], name);
    if (target_guides[g].size() != target_guides[0].size())
      throw std::invalid_argument(name + ": size " + size_str(target_guides[g]) + " differs from target_guides[0] " +
                                  size_str(target_guides[0]));
  }
  const int min_side = 2 * p.patch_size + 1;
  if (std::min(target_guides[0].cols, target_guides[0].rows) < min_side)
    throw std::invalid_argument("target_guides: " + size_str(target_guides[0]) + " is smaller than 2 * patch_size + 1 = " +
                                std::to_string(min_side) + " pixels on a side");
  for (size_t e = 0; e < exemplars.size(); ++e) {
    const std::string ex = "exemplars[" + std::to_string(e) + "]";
    const SynthesisExemplar& x = exemplars[e];
    check_image(x.style, ex + ".style");
    if (x.style.channels() != exemplars[0].style.channels())
      throw std::invalid_argument(ex + ".style: " + std::to_string(x.style.channels()) + " channels, exemplars[0] has " +
                                  std::to_string(exemplars[0].style.channels()));
    if (std::min(x.style.cols, x.style.rows) < min_side)
      throw std::invalid_argument(ex + ".style: " + size_str(x.style) + " is smaller than 2 * patch_size + 1 = " +
                                  std::to_string(min_side) + " pixels on a side");
    if (x.guides.size() != target_guides.size())
      throw std::invalid_argument(ex + ".guides: " + std::to_string(x.guides.size()) + " guides but " +
                                  std::to_string(target_guides.size()) + " target guides");
    for (size_t g = 0; g < x.guides.size(); ++g) {
      const std::string name = ex + ".guides[" + std::to_string(g) + "]";
      check_image(x.guides[g], name);
      if (x.guides[g].size() != x.style.size())
        throw std::invalid_argument(name + ": size " + size_str(x.guides[g]) + " differs from its style's " + size_str(x.style));
      if (x.guides[g].channels() != target_guides[g].channels())
        throw std::invalid_argument(name + ": " + std::to_string(x.guides[g].channels()) + " channels but target_guides[" +
                                    std::to_string(g) + "] has " + std::to_string(target_guides[g].channels()));
    }
  }
  if (!mask.empty()) {
    check_image(mask, "target_mask");
    if (mask.size() != target_guides[0].size())
      throw std::invalid_argument("target_mask: size " + size_str(mask) + " differs from the target guides' " +
                                  size_str(target_guides[0]));
  }
}

// `m` at `size` (area averaging when shrinking) as float in 8-bit units.
cv::Mat resized_units(const cv::Mat& m, cv::Size size) {
  cv::Mat f;
  m.convertTo(f, CV_32F, unit_scale(m.depth()));
  if (f.size() == size) return f;
  cv::Mat out;
  cv::resize(f, out, size, 0, 0, cv::INTER_AREA);
  return out;
}

// Writes `img` (float, 8-bit units) scaled by `scale` into features [offset, offset + channels) of the
// pixels from `first_pixel` on, `stride` pixels per row.
void put_features(std::vector<Feat>& feat, int D, size_t first_pixel, size_t stride, const cv::Mat& img, int offset,
                  float scale) {
  const int c = img.channels();
  for (int y = 0; y < img.rows; ++y) {
    const float* row = img.ptr<float>(y);
    Feat* f = &feat[(first_pixel + y * stride) * D];
    for (int x = 0; x < img.cols; ++x)
      for (int k = 0; k < c; ++k) f[x * D + offset + k] = synth::to_feat(row[x * c + k] * scale);
  }
}

cv::Mat dilated(const cv::Mat& m, int r) {
  cv::Mat out;
  cv::dilate(m, out, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * r + 1, 2 * r + 1)));
  return out;
}

struct Setup {
  int ns = 0, D = 8;
  float style_scale = 1;
  std::vector<float> guide_scale;
  std::vector<int> guide_offset;
};

// Level `shrink` (0 = full resolution): every image at size >> shrink.
Level build_level(const std::vector<SynthesisExemplar>& exemplars, const std::vector<cv::Mat>& target_guides,
                  const cv::Mat& foreground, const Setup& su, int shrink, int patch) {
  Level lv;
  lv.patch = patch;
  lv.r = patch / 2;
  lv.D = su.D;
  lv.ns = su.ns;
  lv.style_scale = su.style_scale;
  for (const SynthesisExemplar& x : exemplars) {
    lv.ex_y.push_back(lv.sh);
    lv.ex_w.push_back(x.style.cols >> shrink);
    lv.ex_h.push_back(x.style.rows >> shrink);
    lv.sw = std::max(lv.sw, lv.ex_w.back());
    lv.sh += lv.ex_h.back();
    lv.valid_area += static_cast<double>(lv.ex_w.back()) * lv.ex_h.back();
  }
  const size_t n_src = static_cast<size_t>(lv.sw) * lv.sh;
  lv.src.assign(n_src * lv.D, synth::to_feat(0.f));
  lv.src_style.assign(n_src * lv.ns, 0.f);
  lv.row_exemplar.assign(lv.sh, -1);
  for (size_t e = 0; e < exemplars.size(); ++e) {
    const cv::Size size(lv.ex_w[e], lv.ex_h[e]);
    const size_t first = static_cast<size_t>(lv.ex_y[e]) * lv.sw;
    for (int y = 0; y < size.height; ++y) {
      lv.row_exemplar[lv.ex_y[e] + y] = static_cast<int>(e);
      if (y >= lv.r && y < size.height - lv.r) lv.valid_rows.push_back(lv.ex_y[e] + y);
    }
    // exemplar rows are sw wide in the atlas: write each through a view of that stride
    const cv::Mat style = resized_units(exemplars[e].style, size);
    cv::Mat atlas_style(size, CV_32FC(lv.ns), &lv.src_style[first * lv.ns], static_cast<size_t>(lv.sw) * lv.ns * sizeof(float));
    style.copyTo(atlas_style);
    put_features(lv.src, lv.D, first, lv.sw, style, 0, su.style_scale);
    for (size_t g = 0; g < exemplars[e].guides.size(); ++g)
      put_features(lv.src, lv.D, first, lv.sw, resized_units(exemplars[e].guides[g], size), su.guide_offset[g],
                   su.guide_scale[g]);
  }

  lv.tw = target_guides[0].cols >> shrink;
  lv.th = target_guides[0].rows >> shrink;
  const cv::Size tsize(lv.tw, lv.th);
  const size_t n_tgt = static_cast<size_t>(lv.tw) * lv.th;
  lv.tgt.assign(n_tgt * lv.D, synth::to_feat(0.f));
  for (size_t g = 0; g < target_guides.size(); ++g)
    put_features(lv.tgt, lv.D, 0, lv.tw, resized_units(target_guides[g], tsize), su.guide_offset[g], su.guide_scale[g]);

  // any foreground coverage makes a coarse pixel foreground, so coarse levels cover the fine foreground
  cv::Mat fg;
  cv::resize(foreground, fg, tsize, 0, 0, cv::INTER_AREA);
  fg = fg > 0;
  cv::Mat region = dilated(fg, lv.r);
  const cv::Mat voted = dilated(region, lv.r);
  cv::Mat border(tsize, CV_8U, cv::Scalar(0));
  border(cv::Rect(lv.r, lv.r, lv.tw - 2 * lv.r, lv.th - 2 * lv.r)).setTo(255);
  region &= border;
  lv.region.assign(region.datastart, region.dataend);
  lv.voted.assign(voted.datastart, voted.dataend);
  lv.region_count = cv::countNonZero(region);
  lv.nnf.assign(n_tgt, Match{-1, -1});
  return lv;
}

Match random_match(const Level& lv, uint64_t& rng) {
  rng = synth::mix64(rng);
  const int y = lv.valid_rows[(rng >> 32) % lv.valid_rows.size()];
  const int w = lv.ex_w[lv.row_exemplar[y]];
  return {lv.r + static_cast<int>((rng & 0xffffffffu) % static_cast<uint32_t>(w - 2 * lv.r)), y};
}

// First matches of a level: random at the coarsest (or each pixel's own place in exemplar 0, in_place),
// else the coarser level's matches scaled up by 2.
void init_matches(Level& lv, const Level* coarse, uint64_t seed, int threads, bool in_place) {
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int y = 0; y < lv.th; ++y)
    for (int x = 0; x < lv.tw; ++x) {
      const size_t t = static_cast<size_t>(y) * lv.tw + x;
      if (!lv.region[t]) continue;
      uint64_t rng = synth::mix64(seed ^ (t * 0xd1b54a32d192ed69ULL));
      if (coarse) {
        const int cx = std::min(x / 2, coarse->tw - 1), cy = std::min(y / 2, coarse->th - 1);
        const size_t ct = static_cast<size_t>(cy) * coarse->tw + cx;
        if (coarse->region[ct]) {
          const Match m = coarse->nnf[ct];
          const int e = coarse->row_exemplar[m.y];
          const int lx = std::clamp(2 * m.x + (x - 2 * cx), lv.r, lv.ex_w[e] - lv.r - 1);
          const int ly = std::clamp(2 * (m.y - coarse->ex_y[e]) + (y - 2 * cy), lv.r, lv.ex_h[e] - lv.r - 1);
          lv.nnf[t] = {lx, lv.ex_y[e] + ly};
          continue;
        }
      }
      lv.nnf[t] = in_place ? Match{std::clamp(x, lv.r, lv.ex_w[0] - lv.r - 1), lv.ex_y[0] + std::clamp(y, lv.r, lv.ex_h[0] - lv.r - 1)}
                           : random_match(lv, rng);
    }
}

// Voting: every voted pixel becomes the average of what the overlapping patches put there. Writes the
// colour (unscaled, 8-bit units) and the target's style features; marks pixels that moved by at least
// `threshold` in `moved` (when given). With `dirty`, only pixels marked there are voted again (the others'
// patches did not change).
void vote(Level& lv, std::vector<float>& colour, std::vector<uint8_t>* moved, float threshold, int threads,
          float centre_sigma = 0, const uint8_t* dirty = nullptr) {
  const int r = lv.r, ns = lv.ns, tw = lv.tw, th = lv.th;
  // each patch's vote weighs by its centre's distance (Gaussian), or all alike when centre_sigma is 0
  std::vector<float> weights((2 * r + 1) * (2 * r + 1), 1.f);
  if (centre_sigma > 0)
    for (int j = -r; j <= r; ++j)
      for (int i = -r; i <= r; ++i)
        weights[(j + r) * (2 * r + 1) + i + r] = std::exp(-(i * i + j * j) / (2 * centre_sigma * centre_sigma));
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int y = 0; y < th; ++y) {
    float sum[4];
    for (int x = 0; x < tw; ++x) {
      const size_t t = static_cast<size_t>(y) * tw + x;
      if (!lv.voted[t]) continue;
      if (dirty && !dirty[t]) {
        if (moved) (*moved)[t] = 0;
        continue;
      }
      std::fill(sum, sum + ns, 0.f);
      int n = 0; float wsum = 0;
      for (int j = -r; j <= r; ++j) {
        const int yy = y + j;
        if (yy < 0 || yy >= th) continue;
        for (int i = -r; i <= r; ++i) {
          const int xx = x + i;
          if (xx < 0 || xx >= tw) continue;
          const size_t u = static_cast<size_t>(yy) * tw + xx;
          if (!lv.region[u]) continue;
          const Match m = lv.nnf[u];
          const float* s = &lv.src_style[(static_cast<size_t>(m.y - j) * lv.sw + (m.x - i)) * ns];
          const float wgt = weights[(j + r) * (2 * r + 1) + i + r];
          for (int k = 0; k < ns; ++k) sum[k] += wgt * s[k];
          wsum += wgt;
          ++n;
        }
      }
      if (n == 0) continue;
      float change = 0;
      for (int k = 0; k < ns; ++k) {
        const float v = sum[k] / wsum;
        change = std::max(change, std::abs(v - colour[t * ns + k]));
        colour[t * ns + k] = v;
        lv.tgt[t * lv.D + k] = synth::to_feat(v * lv.style_scale);
      }
      if (moved) (*moved)[t] = change >= threshold;
    }
  }
}

// At the coarsest level the target has no style yet (a vote of random matches is a flat blur that would
// pull every match to flat source patches): the first search there matches the guides alone.
void guides_only_search(Level& lv, const SynthesisParams& p, uint64_t seed, int threads, const Progress& progress) {
  const std::vector<Feat> src = lv.src;
  for (size_t i = 0; i < lv.src.size(); i += lv.D) std::fill(&lv.src[i], &lv.src[i] + lv.ns, synth::to_feat(0.f));
  synth::SearchSettings s;
  s.uniformity = p.uniformity;
  s.iters = p.patchmatch_iters;
  s.seed = synth::mix64(seed ^ 0x5bd1e995u);
  s.threads = threads;
  std::vector<uint8_t> changed(lv.region.size(), 0);
  synth::patchmatch(lv, lv.region, s, changed, progress);
  lv.src = src;
}

// The output's own vote weighs each patch by a Gaussian of its centre's distance: where neighbouring
// matches disagree this keeps more of the texture than a plain average (measured on spheres512: detail
// +2%, coherence +2.6% against sigma 0); the rounds before it vote plainly (EbSynth's way).
constexpr float kOutputVoteSigma = 1.25f;

// Search + vote rounds at one level; pixels that stopped moving rest until a neighbour moves again.
void run_rounds(Level& lv, std::vector<float>& colour, const SynthesisParams& p, float uniformity, uint64_t seed,
                int threads, const Progress& progress, bool final_level, int max_radius) {
  std::vector<uint8_t> active = lv.region, moved(lv.region.size(), 0), changed(lv.region.size(), 0);
  for (int round = 0; round < p.search_vote_iters; ++round) {
    synth::SearchSettings s;
    s.uniformity = uniformity;
    s.iters = p.patchmatch_iters;
    s.seed = synth::mix64(seed + static_cast<uint64_t>(round));
    s.threads = threads;
    s.max_radius = max_radius;
    std::fill(changed.begin(), changed.end(), 0);
    synth::patchmatch(lv, active, s, changed, progress);
    const bool last = round == p.search_vote_iters - 1;
    const float sigma = last && final_level ? kOutputVoteSigma : 0.f;
    const cv::Mat dirty = dilated(cv::Mat(lv.th, lv.tw, CV_8U, changed.data()), lv.r);
    vote(lv, colour, last || p.stop_threshold == 0 ? nullptr : &moved, static_cast<float>(p.stop_threshold), threads,
         sigma, sigma > 0 ? nullptr : dirty.data);
    if (!last && p.stop_threshold > 0) {
      const cv::Mat moved_mat(lv.th, lv.tw, CV_8U, moved.data());
      const cv::Mat near_moved = dilated(moved_mat, lv.r);
      for (size_t t = 0; t < active.size(); ++t) active[t] = lv.region[t] && near_moved.data[t];
    }
    progress.report(static_cast<double>(round + 1) / std::max(1, p.search_vote_iters));
  }
}

}  // namespace

SynthesisResult synthesize(const std::vector<SynthesisExemplar>& exemplars, const std::vector<cv::Mat>& target_guides,
                           const cv::Mat& target_mask, const SynthesisParams& params, const Progress& progress) {
  validate(exemplars, target_guides, target_mask, params);
  const int threads = params.threads > 0 ? params.threads : omp_get_max_threads();
  const int patch = params.patch_size;

  // cost weights as feature scales: sqrt(weight / channels) per channel, as EbSynth normalises them
  Setup su;
  su.ns = exemplars[0].style.channels();
  su.style_scale = std::sqrt(params.style_weight / su.ns);
  int channels = su.ns;
  for (size_t g = 0; g < target_guides.size(); ++g) {
    const float w = params.guide_weights.empty() ? 1.0f / target_guides.size() : params.guide_weights[g];
    const int c = target_guides[g].channels();
    su.guide_scale.push_back(std::sqrt(w / c));
    su.guide_offset.push_back(channels);
    channels += c;
  }
  su.D = (channels + 7) / 8 * 8;

  const cv::Size tsize = target_guides[0].size();
  cv::Mat foreground(tsize, CV_8U, cv::Scalar(255));
  if (!target_mask.empty()) {
    cv::Mat first;
    cv::extractChannel(target_mask, first, 0);
    first.convertTo(first, CV_32F, unit_scale(target_mask.depth()));
    foreground = first > 127.5f;
  }

  // as many levels as keep every image's small side at 2 * patch + 1 or more (EbSynth's rule)
  int min_side = std::min(tsize.width, tsize.height);
  for (const SynthesisExemplar& x : exemplars) min_side = std::min({min_side, x.style.cols, x.style.rows});
  int max_levels = 1;
  while ((min_side >> max_levels) >= 2 * patch + 1) ++max_levels;
  const int levels = params.pyramid_levels < 0 ? max_levels : std::min(params.pyramid_levels, max_levels);

  SynthesisResult result;
  result.image = cv::Mat::zeros(tsize, CV_MAKETYPE(exemplars[0].style.depth(),
                                                   su.ns + (!target_mask.empty() && su.ns != 2 && su.ns != 4)));
  result.nnf = cv::Mat(tsize, CV_32SC3, cv::Scalar(-1, -1, -1));
  if (cv::countNonZero(foreground) == 0) return result;

  Level coarse;
  std::vector<float> colour;
  for (int level = 0; level < levels; ++level) {
    const int shrink = levels - 1 - level;
    Level lv = build_level(exemplars, target_guides, foreground, su, shrink, patch);
    const uint64_t level_seed = synth::mix64(params.seed * 0x100000001b3ULL + static_cast<uint64_t>(level));
    init_matches(lv, level == 0 ? nullptr : &coarse, level_seed, threads, params.start_in_place);
    colour.assign(static_cast<size_t>(lv.tw) * lv.th * lv.ns, 0.f);
    if (level == 0 && !params.start_in_place) guides_only_search(lv, params, level_seed, threads, progress);
    vote(lv, colour, nullptr, 0.f, threads);
    const double done = level / static_cast<double>(levels);
    // Above the two coarsest levels the global layout is settled: jumps across more than an eighth of
    // the atlas almost never win there (0.2% of tries on spheres512 against 8% at radius 1) but cost a
    // cache miss each, so the random search starts at an eighth.
    const int max_radius = level >= 2 ? std::max(lv.sw, lv.sh) / 8 : 0;
    run_rounds(lv, colour, params, params.uniformity, level_seed, threads,
               progress.sub(done, done + 1.0 / levels), level == levels - 1 && !params.extra_pass_3x3, max_radius);
    if (level == levels - 1 && params.extra_pass_3x3) {
      lv.patch = 3;
      lv.r = 1;
      run_rounds(lv, colour, params, 0.f, synth::mix64(level_seed + 1), threads, progress.sub(1.0, 1.0), true, max_radius);
    }
    coarse = std::move(lv);
  }

  // the finest level's vote, back in the style's depth; nothing outside the mask
  const Level& fine = coarse;
  const int out_c = result.image.channels();
  const double to_depth = 1.0 / unit_scale(result.image.depth());
  cv::Mat out_f(tsize, CV_32FC(out_c), cv::Scalar::all(0));
  for (int y = 0; y < tsize.height; ++y) {
    float* o = out_f.ptr<float>(y);
    const uint8_t* fg = foreground.ptr<uint8_t>(y);
    cv::Vec3i* nn = result.nnf.ptr<cv::Vec3i>(y);
    for (int x = 0; x < tsize.width; ++x) {
      if (!fg[x]) continue;
      const size_t t = static_cast<size_t>(y) * tsize.width + x;
      for (int k = 0; k < su.ns; ++k) o[x * out_c + k] = colour[t * su.ns + k];
      if (out_c > su.ns) o[x * out_c + su.ns] = 255.f;
      // at the border, the pixel's place in its nearest inner neighbour's patch
      const int cx = std::clamp(x, fine.r, fine.tw - fine.r - 1), cy = std::clamp(y, fine.r, fine.th - fine.r - 1);
      const Match m = fine.nnf[static_cast<size_t>(cy) * fine.tw + cx];
      const int e = fine.row_exemplar[m.y];
      nn[x] = cv::Vec3i(e, m.x + x - cx, m.y + y - cy - fine.ex_y[e]);
    }
  }
  out_f.convertTo(result.image, result.image.depth(), to_depth);
  return result;
}

}  // namespace toonsynth
