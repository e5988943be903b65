// Internal to the synthesis stage (synthesis.cpp builds the pyramid and votes, synthesis_search.cpp
// searches): the data of one pyramid level.
#pragma once

#include <cstdint>
#include <vector>

#include "toonsynth/progress.hpp"

namespace toonsynth::synth {

#if defined(__AVX2__) && defined(__F16C__) && defined(__FMA__)
#define TOONSYNTH_SYNTH_SIMD 1
using Feat = uint16_t;  // IEEE half floats: half the memory the random search walks through
#else
using Feat = float;
#endif

Feat to_feat(float v);

// Centre of a source patch, in atlas pixels.
struct Match {
  int32_t x, y;
};

// One pyramid level. The exemplars are stacked vertically into one atlas (x = 0, widths may differ);
// a patch centre is valid when its whole patch lies inside one exemplar.
// Features per pixel: style channels then guide channels, each pre-scaled by sqrt(weight / channels) so a
// plain sum of squared differences is the weighted cost; values in 8-bit units; padded with zeros to D.
struct Level {
  int patch = 5, r = 2;
  int D = 8;   // features per pixel, a multiple of 8
  int ns = 3;  // style channels
  float style_scale = 1;

  int sw = 0, sh = 0;                 // atlas size
  std::vector<Feat> src;              // sw * sh * D
  std::vector<float> src_style;       // sw * sh * ns, unscaled, what voting copies
  std::vector<int> row_exemplar;      // per atlas row, -1 in no exemplar
  std::vector<int> ex_y, ex_w, ex_h;  // per exemplar: first atlas row, width, height
  std::vector<int> valid_rows;        // atlas rows that can hold a patch centre
  double valid_area = 0;              // pixels of all exemplars

  int tw = 0, th = 0;            // target size
  std::vector<Feat> tgt;         // tw * th * D; the style part is rewritten by every vote
  // pixels that get a match: the foreground dilated by r, less the r-wide image border (so every target
  // patch lies inside the image; border pixels are voted from the patches of their inner neighbours)
  std::vector<uint8_t> region;
  std::vector<uint8_t> voted;    // pixels that get a colour: the region dilated by r
  std::vector<Match> nnf;        // tw * th, meaningful inside `region`
  int region_count = 0;

  bool valid(int x, int y) const {
    if (y < 0 || y >= sh) return false;
    const int e = row_exemplar[y];
    return e >= 0 && x >= r && x < ex_w[e] - r && y >= ex_y[e] + r && y < ex_y[e] + ex_h[e] - r;
  }
};

struct SearchSettings {
  float uniformity = 0;
  int iters = 4;
  uint64_t seed = 0;  // already mixed with level and round
  int max_radius = 0;  // largest random-search radius; 0 = the whole atlas
  int threads = 1;
};

// Runs PatchMatch passes (propagation + random search, EbSynth's cost with uniformity) over the region
// pixels with active[t] != 0, improving lv.nnf in place; sets changed[t] = 1 where a match changed. Deterministic for any thread count: the target is
// cut into a fixed number of row bands, each sees the other bands' matches and source occupancy as they
// were at the start of the pass.
void patchmatch(Level& lv, const std::vector<uint8_t>& active, const SearchSettings& settings,
                std::vector<uint8_t>& changed, const Progress& progress);

// A 64-bit mix (splitmix64's finaliser): per-pixel random streams from (seed, level, round, pixel).
inline uint64_t mix64(uint64_t z) {
  z += 0x9e3779b97f4a7c15ULL;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

}  // namespace toonsynth::synth
