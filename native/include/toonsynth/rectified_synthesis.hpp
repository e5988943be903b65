// Appearance synthesis per layer in the painted frame's own orientation (paper section 3.2, made to
// survive rotation): each layer is synthesised in the pixels of one voted painted frame (drawn by the vote),
// where the exemplar patches have the orientation the artist painted, and the result is carried into the
// target by the layer's composed maps (the same forward rasterisation that renders the guides), then the
// layers are composited back to front with their synthesised soft alpha.
#pragma once

#include <opencv2/core.hpp>
#include <vector>

#include "toonsynth/progress.hpp"
#include "toonsynth/synthesis.hpp"
#include "toonsynth/target_frame.hpp"

namespace toonsynth {

struct RectifiedSynthesisResult {
  cv::Mat image;   // CV_8UC4 straight RGBA, options.size: the synthesised frame
  cv::Mat labels;  // CV_32SC1 label of the top layer (label_id), 0 on the background
  // Per layer: the voted frame (index into vote.weights) whose pixels and paint it was synthesised from
  // (draw_paint_frame), -1 when no voted frame painted the layer (it is then not drawn).
  std::vector<int> rectified_frame;
};

// The voted frame whose paint a layer is synthesised from: frame k (weights[k] > 0 and painted[k]) with
// probability weights[k]^(5 / sigma_space), normalised over those frames, at the draw u in [0, 1) (the
// frames in index order over [0, 1)). At the default sigma_space 5 the odds are the vote itself; more
// smoothing (the Boiling control) flattens them towards every voted frame alike; sigma_space <= 0 always
// gives the heaviest (the first on a tie): steady paint. -1 when no voted frame painted the layer.
int draw_paint_frame(const std::vector<double>& weights, const std::vector<bool>& painted, double sigma_space, double u);

// One target frame: `guides` is target_guides(poser, vote, target_joints, options) in Full mode with
// sampled painted layers (vote.exemplars, vote.crops and the voted P_d / P_r in vote.meshes /
// vote.residuals). One draw u per frame from params.seed, shared by every layer (the character is
// repainted as a whole, as the artist repainted each exemplar frame). Per layer l, with h =
// draw_paint_frame(its weights: vote.layer_weights[l] or vote.weights, options.sigma_space, u):
//   1. the blended texture P^_t is rendered in frame h's pixels through h's own composed map: the target
//      layer's shape and appearance, laid out as the artist painted it in h;
//   2. guided synthesis (params; G_seg and G_app with options.sigma_space, as target_guides builds them;
//      the target's G_app is h's own paint where h painted the layer, P^_t beyond it) of that layer alone
//      from frame h's painted pixels of the same layer -- no patch of another layer can land in it --
//      starting in place (SynthesisParams::start_in_place); the seed is derived from params.seed and l;
//   3. the synthesised layer (RGBA; its alpha is the painted edge) is rendered into the target through h's
//      map and the target's composed map, exactly as the guide render samples a painted layer.
// Same inputs and seed, byte-identical output, whatever the thread count.
// Throws std::invalid_argument naming the argument on bad input; Cancelled when cancelled.
RectifiedSynthesisResult synthesize_rectified(const PuppetPoser& poser, const VotedFrames& vote,
                                              const TargetGuides& guides, const GuideOptions& options,
                                              const SynthesisParams& params, const Progress& progress = {});

}  // namespace toonsynth
