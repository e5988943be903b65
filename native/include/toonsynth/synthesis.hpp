// Guided patch-based appearance synthesis, StyLit class (paper section 3.2).
//
// The output takes the style of one or more exemplars (source frames) and is arranged so that its guides
// match the target guides: multi-scale PatchMatch over patches of style + weighted guide channels, with
// EbSynth's uniformity term so the exemplar is used evenly, and voting of overlapping patches.
// Results are byte-identical for a seed whatever the thread count.
#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "toonsynth/progress.hpp"

namespace toonsynth {

// One source frame: its style (what is copied into the output) and its guides (what is matched).
struct SynthesisExemplar {
  cv::Mat style;                // H x W x Cs (1..4 channels; alpha is synthesised like a colour), CV_8U, CV_16U or CV_32F in [0,1]
  std::vector<cv::Mat> guides;  // one per guide, each H x W x Cg (1..4 channels), same size as `style`, any of those depths
};

// Defaults are EbSynth's (ebsynth 2019 command line), so its settings carry over unchanged.
struct SynthesisParams {
  float style_weight = 1.0f;         // weight of the style term, split evenly over the style channels
  std::vector<float> guide_weights;  // one per guide, each split evenly over that guide's channels; empty = 1/#guides each
  float uniformity = 3500.0f;        // weight of the uniformity term (EbSynth's scale: 8-bit values squared per patch)
  int patch_size = 5;                // odd, >= 3
  int pyramid_levels = -1;           // -1 = as many as fit (the coarsest small side stays >= 2 * patch_size + 1)
  int search_vote_iters = 6;         // search + vote rounds per pyramid level
  int patchmatch_iters = 4;          // PatchMatch passes (propagation + random search) per search
  int stop_threshold = 5;            // a pixel whose voted colour moved less than this (8-bit units) rests next search; 0 = never
  bool extra_pass_3x3 = false;       // finish with one more round of the finest level with 3x3 patches, no uniformity
  // The coarsest level's first matches are each target pixel's own place in exemplar 0 (which must have the
  // target's size: they share a layout) instead of random ones matched on the guides alone. Where the target
  // is that exemplar the synthesis then keeps it exactly; elsewhere the search moves away only where it finds
  // better patches. Rectified synthesis runs so (a random start averages a thin flat part's grain away).
  bool start_in_place = false;
  uint64_t seed = 0;                 // every random choice derives from it
  int threads = 0;                   // 0 = OpenMP's default (all cores); the result does not depend on it
};

struct SynthesisResult {
  // H x W (target size), the style's depth; channels = the style's, plus one alpha channel (the mask) when a
  // target mask is given and the style has no alpha of its own. Pixels outside the mask are 0.
  cv::Mat image;
  // H x W CV_32SC3: per target pixel (exemplar index, x, y) of the exemplar pixel it corresponds to: the
  // centre of the source patch matched to the patch around it (at the r-wide image border, its place in the
  // nearest inner pixel's match); exemplar-local pixel indices; (-1, -1, -1) outside the mask.
  cv::Mat nnf;
};

// Synthesises the target described by `target_guides` (same guide order and channel counts as each
// exemplar's guides) from `exemplars`. `target_mask` empty = the whole target; else an H x W (x 1..4) image,
// foreground where its first channel is above half range: only the foreground is synthesised.
// Throws std::invalid_argument naming the offending argument on bad input; Cancelled when cancelled.
SynthesisResult synthesize(const std::vector<SynthesisExemplar>& exemplars, const std::vector<cv::Mat>& target_guides,
                           const cv::Mat& target_mask, const SynthesisParams& params, const Progress& progress = {});

}  // namespace toonsynth
