// One target frame (paper 3.2): blend the voted source frames, pose the result on the stylized target
// skeleton, render it and build both guides G_seg and G_app.
#pragma once

#include <opencv2/core.hpp>
#include <vector>

#include "toonsynth/blend.hpp"
#include "toonsynth/guides.hpp"
#include "toonsynth/posing.hpp"
#include "toonsynth/progress.hpp"
#include "toonsynth/raster.hpp"

namespace toonsynth {

// The paper's ablation (section 4): what the target frame's puppet is made of.
enum class BlendMode {
  SkeletonOnly,      // template meshes posed by the skeleton, template textures
  ArapBlend,         // + N-way ARAP blend of P_d
  ArapBlendResidual, // + linear blend of the residual fields P_r
  Full,              // + blended rectified textures P_t
};

// The voted source frames of one target frame, per layer and example.
struct VotedFrames {
  std::vector<double> weights;                       // K, summing to 1
  // Optional [layer][k], each summing to 1: a layer's own weights over the same K frames (split body:
  // a layer blends the vote of its body half). Empty = `weights` for every layer.
  std::vector<std::vector<double>> layer_weights;
  std::vector<Points> source_joints;                 // K stylized source skeletons S_p(i), J x 2
  std::vector<std::vector<Points>> meshes;           // [layer][k] P_d in source-frame pixels
  std::vector<std::vector<cv::Mat>> residuals;       // [layer][k] CV_32FC2 (needed from ArapBlendResidual)
  std::vector<std::vector<cv::Mat>> textures;        // [layer][k] rectified RGBA (needed for Full)
  // Optional, one per layer: residuals[l][k] and textures[l][k] cover only this template-space
  // rectangle (the analysis keeps each layer's crop, not the whole canvas, to bound memory).
  // Empty = they are full template-canvas images.
  std::vector<cv::Rect> crops;
  // Optional, for Full mode: [layer][k] the painted layers with their composed maps (over crops[l], or
  // the template canvas without crops). Given, they replace `textures`: P_t is sampled, not resampled.
  std::vector<std::vector<ExemplarLayer>> exemplars;
};

struct GuideOptions {
  BlendMode mode = BlendMode::Full;
  cv::Size size;                 // output frame size
  double sigma_space = kAppearanceSigmaSpace;  // G_app smoothing (the user's "boiling" control)
  std::vector<int> draw_order;   // back to front; empty = layer index order
};

struct TargetGuides {
  std::vector<Points> posed;        // per layer, output pixels
  std::vector<cv::Mat> textures;    // per layer blended rectified texture P^_t (Full mode), CV_32FC4 straight,
  std::vector<cv::Mat> residuals;   // and residual P^_r (from ArapBlendResidual), CV_32FC2, both over
  std::vector<cv::Rect> rois;       // this template-space rectangle (the layer's mesh box + 2 px)
  RenderResult render;              // blended texture rendered (rgba) and labels
  cv::Mat seg;                      // G_seg CV_8UC3
  cv::Mat app;                      // G_app CV_32FC4 straight alpha
};

// One painted exemplar frame's layers as the renderer samples them (built once per painted frame,
// shared by every target frame that votes for it: no per-frame copies).
struct PaintedFrame {
  std::vector<ExemplarLayer> layers;
};

// A painted frame's PaintedFrame: exemplar_layer of each of the poser's layers from the frame's painted
// layer images (one size), their optional sub-label maps (empty Mat = none, else the image's size), P_d
// (`deformed`) and P_r (`fields`: empty, or one per layer over crops[l]). Throws std::invalid_argument
// naming the argument unless there is one of each per layer.
PaintedFrame painted_frame(const PuppetPoser& poser, const std::vector<cv::Mat>& frame_layers,
                           const std::vector<cv::Mat>& frame_labels, const std::vector<Points>& deformed,
                           const std::vector<cv::Rect>& crops, const std::vector<cv::Mat>& fields = {});

// Blend + pose + render + both guides for one target frame (stylized target skeleton given).
TargetGuides target_guides(const PuppetPoser& poser, const VotedFrames& vote, const Points& target_joints,
                           const GuideOptions& options, const Progress& progress = {});
// The same, reusing the buffers of a previous frame's result (same size): the per-frame loop form.
// Its images are overwritten in place, so clone() whatever of the previous frame is still needed.
void target_guides(const PuppetPoser& poser, const VotedFrames& vote, const Points& target_joints,
                   const GuideOptions& options, TargetGuides& out, const Progress& progress = {});

}  // namespace toonsynth
