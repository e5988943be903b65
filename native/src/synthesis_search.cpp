// PatchMatch search of the synthesis stage: SIMD patch distances with early termination, EbSynth's
// uniformity term, and a band decomposition that keeps the result independent of the thread count.
#include <omp.h>

#include <algorithm>
#include <cstring>
#include <limits>

#include "synthesis_internal.hpp"

#ifdef TOONSYNTH_SYNTH_SIMD
#include <immintrin.h>
#endif

namespace toonsynth::synth {

Feat to_feat(float v) {
#ifdef TOONSYNTH_SYNTH_SIMD
  return _cvtss_sh(v, _MM_FROUND_TO_NEAREST_INT);
#else
  return v;
#endif
}

namespace {

// The target patch around (x, y) as floats, p rows of p * D values (region pixels are >= r from the border).
void gather_target(const Level& lv, int x, int y, float* tp) {
  const int p = lv.patch, r = lv.r, D = lv.D, row_len = p * D;
  for (int j = 0; j < p; ++j) {
    const Feat* f = &lv.tgt[(static_cast<size_t>(y + j - r) * lv.tw + x - r) * D];
    float* o = tp + j * row_len;
#ifdef TOONSYNTH_SYNTH_SIMD
    for (int k = 0; k < row_len; k += 8)
      _mm256_storeu_ps(o + k, _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(f + k))));
#else
    std::memcpy(o, f, row_len * sizeof(float));
#endif
  }
}

#ifdef TOONSYNTH_SYNTH_SIMD
inline float hsum(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}
#endif

// Sum of squared differences between the gathered target patch and the source patch whose top-left
// feature is `s`; stops after the first row at which it exceeds `bound` (the caller then rejects it).
inline float patch_ssd(const float* tp, const Feat* s, size_t src_row, int p, int row_len, float bound) {
#ifdef TOONSYNTH_SYNTH_SIMD
  __m256 acc0 = _mm256_setzero_ps(), acc1 = _mm256_setzero_ps();
  float e = 0;
  for (int j = 0; j < p; ++j, s += src_row, tp += row_len) {
    int k = 0;
    for (; k + 16 <= row_len; k += 16) {
      const __m256 a = _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(s + k)));
      const __m256 b = _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(s + k + 8)));
      const __m256 da = _mm256_sub_ps(_mm256_loadu_ps(tp + k), a);
      const __m256 db = _mm256_sub_ps(_mm256_loadu_ps(tp + k + 8), b);
      acc0 = _mm256_fmadd_ps(da, da, acc0);
      acc1 = _mm256_fmadd_ps(db, db, acc1);
    }
    if (k < row_len) {
      const __m256 a = _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(s + k)));
      const __m256 da = _mm256_sub_ps(_mm256_loadu_ps(tp + k), a);
      acc0 = _mm256_fmadd_ps(da, da, acc0);
    }
    e = hsum(_mm256_add_ps(acc0, acc1));
    if (e > bound) return e;
  }
  return e;
#else
  float e = 0;
  for (int j = 0; j < p; ++j, s += src_row, tp += row_len) {
    for (int k = 0; k < row_len; ++k) {
      const float d = tp[k] - s[k];
      e += d * d;
    }
    if (e > bound) return e;
  }
  return e;
#endif
}

// Occupancy (EbSynth's uniformity term): Omega(q) counts the target patches that cover source pixel q,
// and a candidate centre s costs the sum of Omega over its patch window. That sum is kept ready per
// centre: W(s) = sum over targets t of the overlap area of the windows at s and at N(t), i.e. the centres
// convolved with the kernel (p - |dx|)(p - |dy|). A lookup is then one load, and a match moving from a to b
// subtracts the kernel at a and adds it at b.
inline void kernel_add(int* w, int sw, int sh, int x, int y, int p, int sign) {
  const int x0 = std::max(-(p - 1), -x), x1 = std::min(p - 1, sw - 1 - x);
  const int y0 = std::max(-(p - 1), -y), y1 = std::min(p - 1, sh - 1 - y);
  for (int dy = y0; dy <= y1; ++dy) {
    int* row = w + static_cast<size_t>(y + dy) * sw + x;
    const int ky = sign * (p - std::abs(dy));
    for (int dx = x0; dx <= x1; ++dx) row[dx] += ky * (p - std::abs(dx));
  }
}

// W from scratch: count the centres, then the separable kernel [1 .. p .. 1] along x and along y.
void window_occupancy(const Level& lv, std::vector<int>& w, int threads) {
  const int sw = lv.sw, sh = lv.sh, p = lv.patch;
  std::vector<int> count(static_cast<size_t>(sw) * sh, 0), tmp(count.size());
  for (size_t t = 0; t < lv.region.size(); ++t)
    if (lv.region[t]) ++count[static_cast<size_t>(lv.nnf[t].y) * sw + lv.nnf[t].x];
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int y = 0; y < sh; ++y)
    for (int x = 0; x < sw; ++x) {
      int v = 0;
      for (int d = -(p - 1); d <= p - 1; ++d)
        if (x + d >= 0 && x + d < sw) v += (p - std::abs(d)) * count[static_cast<size_t>(y) * sw + x + d];
      tmp[static_cast<size_t>(y) * sw + x] = v;
    }
#pragma omp parallel for schedule(static) num_threads(threads)
  for (int y = 0; y < sh; ++y)
    for (int x = 0; x < sw; ++x) {
      int v = 0;
      for (int d = -(p - 1); d <= p - 1; ++d)
        if (y + d >= 0 && y + d < sh) v += (p - std::abs(d)) * tmp[static_cast<size_t>(y + d) * sw + x];
      w[static_cast<size_t>(y) * sw + x] = v;
    }
}

struct Band {
  int y0, y1;
};

struct PassContext {
  Level& lv;
  const std::vector<uint8_t>& active;
  const std::vector<Match>& nnf_start;  // matches at the start of the pass (read across band borders)
  std::vector<float>& err;
  std::vector<uint8_t>& changed;
  float occ_scale;  // uniformity / (patch area * ideal occupancy)
  bool use_occ;
  uint64_t seed;
  bool forward;
  int max_radius;
};

// One PatchMatch pass over one band, in scan order (reversed on odd passes), updating the band's own
// occupancy copy `om` as matches change.
void search_band(PassContext& c, Band band, int* om, std::vector<float>& tp) {
  Level& lv = c.lv;
  const int p = lv.patch, r = lv.r, D = lv.D, tw = lv.tw, sw = lv.sw;
  const int row_len = p * D;
  const size_t src_row = static_cast<size_t>(sw) * D;
  const int q = c.forward ? 1 : -1;
  const int xs = c.forward ? 0 : tw - 1, xe = c.forward ? tw : -1;
  const int ys = c.forward ? band.y0 : band.y1 - 1, ye = c.forward ? band.y1 : band.y0 - 1;
  const int max_radius = c.max_radius;

  for (int y = ys; y != ye; y += q) {
    for (int x = xs; x != xe; x += q) {
      const size_t t = static_cast<size_t>(y) * tw + x;
      if (!lv.region[t] || !c.active[t]) continue;
      gather_target(lv, x, y, tp.data());
      Match cur = lv.nnf[t];
      float cur_err = c.err[t];
      float cur_total = cur_err + (c.use_occ ? c.occ_scale * om[static_cast<size_t>(cur.y) * sw + cur.x] : 0.f);

      auto try_match = [&](int sx, int sy) {
        if ((sx == cur.x && sy == cur.y) || !lv.valid(sx, sy)) return;
        const float occ = c.use_occ ? c.occ_scale * om[static_cast<size_t>(sy) * sw + sx] : 0.f;
        const float budget = cur_total - occ;
        if (budget <= 0) return;
        const Feat* s = &lv.src[(static_cast<size_t>(sy - r) * sw + (sx - r)) * D];
        const float e = patch_ssd(tp.data(), s, src_row, p, row_len, budget);
        if (e >= budget) return;
        if (c.use_occ) {
          kernel_add(om, sw, lv.sh, cur.x, cur.y, p, -1);
          kernel_add(om, sw, lv.sh, sx, sy, p, +1);
        }
        cur = {sx, sy};
        cur_err = e;
        cur_total = e + (c.use_occ ? c.occ_scale * om[static_cast<size_t>(sy) * sw + sx] : 0.f);
      };

      // propagation from the neighbours already visited in this pass (or, across a band border, as
      // they were at the start of the pass)
      const int xn = x - q, yn = y - q;
      if (xn >= 0 && xn < tw && lv.region[t - q]) {
        const Match m = lv.nnf[t - q];
        try_match(m.x + q, m.y);
      }
      if (yn >= 0 && yn < lv.th) {
        const size_t u = static_cast<size_t>(yn) * tw + x;
        if (lv.region[u]) {
          const Match m = (yn >= band.y0 && yn < band.y1) ? lv.nnf[u] : c.nnf_start[u];
          try_match(m.x, m.y + q);
        }
      }
      // random search in windows around the best match so far, radius halving from the whole atlas
      // down to 1; all candidates are drawn first so their memory can be fetched in parallel
      uint64_t rng = mix64(c.seed ^ (t * 0x9e3779b97f4a7c15ULL));
      Match cand[64];
      int n_cand = 0;
      for (int radius = max_radius; radius >= 1; radius /= 2) {
        const int x0 = std::max(cur.x - radius, r), x1 = std::min(cur.x + radius + 1, sw - r);
        const int y0 = std::max(cur.y - radius, r), y1 = std::min(cur.y + radius + 1, lv.sh - r);
        if (x1 <= x0 || y1 <= y0) continue;
        rng = mix64(rng);
        const Match m{x0 + static_cast<int>((rng & 0xffffffffu) % static_cast<uint32_t>(x1 - x0)),
                      y0 + static_cast<int>((rng >> 32) % static_cast<uint32_t>(y1 - y0))};
        cand[n_cand++] = m;
        if (c.use_occ) __builtin_prefetch(om + static_cast<size_t>(m.y) * sw + m.x);
        for (int j = -r; j <= r; ++j) {
          const size_t row = static_cast<size_t>(m.y + j) * sw + m.x - r;
          __builtin_prefetch(&lv.src[row * D]);
          __builtin_prefetch(&lv.src[row * D] + row_len - 1);
        }
      }
      for (int i = 0; i < n_cand; ++i) try_match(cand[i].x, cand[i].y);
      if (cur.x != lv.nnf[t].x || cur.y != lv.nnf[t].y) {
        lv.nnf[t] = cur;
        c.changed[t] = 1;
      }
      c.err[t] = cur_err;
    }
  }
}

}  // namespace

void patchmatch(Level& lv, const std::vector<uint8_t>& active, const SearchSettings& settings,
                std::vector<uint8_t>& changed, const Progress& progress) {
  const int tw = lv.tw, th = lv.th, r = lv.r, D = lv.D;
  const size_t n_src = static_cast<size_t>(lv.sw) * lv.sh;
  const int threads = std::max(1, settings.threads);

  // Fixed band count (never the thread count): the bands' view of each other only changes between passes.
  // Few bands: each band misses the others' moves until the pass ends, and missing most of them (8 bands)
  // made the occupancy term overshoot and cost texture (spheres512 detail 0.89 vs 0.94 with 4 bands).
  const int bands = std::clamp(th / 16, 1, 4);
  std::vector<Band> band(bands);
  for (int k = 0; k < bands; ++k) band[k] = {k * th / bands, (k + 1) * th / bands};

  const bool use_occ = settings.uniformity > 0;
  // EbSynth's normalisation: occupancy / patch area relative to the ideal (every source pixel equally used).
  const double ideal = static_cast<double>(lv.region_count) / std::max(1.0, lv.valid_area) * lv.patch * lv.patch;
  const float occ_scale = static_cast<float>(settings.uniformity / (lv.patch * lv.patch * std::max(ideal, 1e-9)));

  std::vector<int> omega;
  std::vector<std::vector<int>> om_band;
  if (use_occ) {
    omega.assign(n_src, 0);
    window_occupancy(lv, omega, threads);
    om_band.assign(bands, omega);
  }

  // current cost of every active pixel's match (the target's style changed with the last vote)
  std::vector<float> err(static_cast<size_t>(tw) * th, 0.f);
#pragma omp parallel num_threads(threads)
  {
    std::vector<float> tp(static_cast<size_t>(lv.patch) * lv.patch * D);
    const size_t src_row = static_cast<size_t>(lv.sw) * D;
#pragma omp for schedule(static)
    for (int y = 0; y < th; ++y)
      for (int x = 0; x < tw; ++x) {
        const size_t t = static_cast<size_t>(y) * tw + x;
        if (!lv.region[t] || !active[t]) continue;
        gather_target(lv, x, y, tp.data());
        const Match m = lv.nnf[t];
        const Feat* s = &lv.src[(static_cast<size_t>(m.y - r) * lv.sw + (m.x - r)) * D];
        err[t] = patch_ssd(tp.data(), s, src_row, lv.patch, lv.patch * D, std::numeric_limits<float>::infinity());
      }
  }

  std::vector<Match> nnf_start;
  for (int it = 0; it < settings.iters; ++it) {
    nnf_start = lv.nnf;
    PassContext ctx{lv, active, nnf_start, err, changed, occ_scale, use_occ, mix64(settings.seed + it), it % 2 == 0,
                    settings.max_radius > 0 ? settings.max_radius : std::max(lv.sw, lv.sh)};
#pragma omp parallel num_threads(std::min(threads, bands))
    {
      std::vector<float> tp(static_cast<size_t>(lv.patch) * lv.patch * D);
#pragma omp for schedule(dynamic, 1)
      for (int k = 0; k < bands; ++k) search_band(ctx, band[k], use_occ ? om_band[k].data() : nullptr, tp);
    }
    if (use_occ) {
      // every band's changes, summed, become everyone's occupancy for the next pass
#pragma omp parallel for schedule(static) num_threads(threads)
      for (long long q = 0; q < static_cast<long long>(n_src); ++q) {
        int v = omega[q];
        for (int k = 0; k < bands; ++k) v += om_band[k][q] - omega[q];
        omega[q] = v;
        for (int k = 0; k < bands; ++k) om_band[k][q] = v;
      }
    }
    progress.throw_if_cancelled();
  }
}

}  // namespace toonsynth::synth
