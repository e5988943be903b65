// Rasterising the posed puppet's layers into the output frame (and a painted exemplar frame's layers
// into its composite): the composed map P_d(x + P_r(x)) of each layer, drawn back to front, with the
// label image the segmentation guide is made from (paper 3.2 "Synthesis of Appearance").
#pragma once

#include <opencv2/core.hpp>
#include <vector>

#include "toonsynth/blend.hpp"
#include "toonsynth/posing.hpp"

namespace toonsynth {

// One painted exemplar frame's layer, sampled where the renderer needs it (the lazy rectified texture
// P_t(x) = S(M(x)), read through one interpolation instead of being resampled onto the template grid first).
struct ExemplarLayer {
  cv::Mat image;               // frame-space RGBA (CV_8UC4 / CV_32FC4, straight) crop of the painted layer
  cv::Point origin{0, 0};      // frame pixel of image(0, 0)
  cv::Mat map;                 // CV_32FC2 composed_map of this frame's P_d and P_r over the layer's grid
  cv::Mat sublabels;           // optional CV_8UC1 (0..14) the size of image: the frame's own sub-labels
  cv::Mat painted_sum;         // optional integral image of image's alpha > 0 (exemplar_layer fills it; the
                               // renderer computes it per call otherwise)
};

// A painted frame's layer as the renderer samples it: the layer image cut to its painted pixels' box
// (+1 px for the bilinear taps), its optional sub-labels (any integer type, clipped to the palette's
// 0..14) cut alike, and the composed map of the frame's P_d (`deformed`) and P_r (`field`, over `crop`)
// at the template pixels of `crop`. The images may be views of the caller's memory: only the box is
// copied. Throws std::invalid_argument on a wrong type or size.
ExemplarLayer exemplar_layer(const PuppetLayer& layer, const cv::Mat& frame_layer, const cv::Mat& frame_sublabels,
                             const Points& deformed, cv::Rect crop, const cv::Mat& field = cv::Mat());

// One layer to rasterise: its template mesh posed into the output frame, and what to sample.
struct LayerDraw {
  const Points* rest = nullptr;             // template-space vertices
  const Triangles* triangles = nullptr;
  Points posed;                             // output-frame vertices (same rows as rest)
  cv::Mat texture;                          // RGBA CV_8UC4/CV_32FC4 straight alpha (unused with exemplars)
  cv::Point texture_origin{0, 0};           // template pixel of texture(0, 0)
  cv::Mat residual;                         // optional CV_32FC2 field u (template(x) ~ rectified(x + u(x)))
  cv::Point residual_origin{0, 0};
  cv::Mat sublabels;                        // optional CV_8UC1 (template canvas, origin 0), values 0..14
  int layer_index = 0;                      // puppet layer number, for the label id
  cv::Rect grid;                            // template pixels whose images are drawn (empty = rest mesh box)
  // Optional: instead of `texture`, the weighted exemplar layers (maps over `grid`; weights sum to 1).
  std::vector<const ExemplarLayer*> exemplars;
  std::vector<double> exemplar_weights;
};

// The composed map M(x) = P(x + u(x)) of a layer at the template pixel centres of `grid`: P is the
// piecewise-affine map of the rest mesh onto `deformed`, u the optional residual field (origin
// field_origin, zero outside it). CV_32FC2 (x, y) output positions; off the mesh the nearest triangle's
// affine map is extended (up to 32 px), NaN beyond.
// Rendering and rectification share it, so a frame rendered with its own P_d, P_r lands exactly.
cv::Mat composed_map(const Points& rest, const Triangles& triangles, const Points& deformed,
                     cv::Rect grid, const cv::Mat& field = cv::Mat(), cv::Point field_origin = {0, 0});

struct RenderResult {
  cv::Mat rgba;    // CV_32FC4, straight alpha, layers composited back to front
  cv::Mat labels;  // CV_32SC1: 0 background, else label_id(layer, sublabel) of the top layer
};

// Label id of a layer / sub-label: 1 + 16 * layer + sublabel (layer 0..31, sublabel 0..14), so ids
// are 1..511; throws std::invalid_argument outside those ranges.
int label_id(int layer, int sublabel);

// Rasterises the layers in the given order (back to front) into an output of `size`. A layer is drawn
// as the fine mesh of its template pixel grid moved by composed_map (posed mesh after the residual):
// each output pixel inside a moved grid triangle shows the template point x under it -- the texture
// (bilinear) at x, or the exemplars sampled at their own maps' images of x -- and is labelled where
// that sample's alpha >= 0.5 (sub-label, nearest: the template's at x, or with exemplars the heaviest
// exemplar's own at its image of x -- none when that frame has none, as in its own guide). Where a folded layer covers a pixel twice, the more
// opaque sample wins (the first on a tie), so the result is the same on any thread count.
// The second form reuses out's buffers when their size matches (no fresh pages per frame).
RenderResult render_layers(const std::vector<LayerDraw>& layers, cv::Size size);
void render_layers(const std::vector<LayerDraw>& layers, cv::Size size, RenderResult& out);

// Labels and composite of a segmented exemplar frame: layers (RGBA, straight, all one size) back to
// front; a pixel's label is that of the top layer with alpha >= 0.5 (sub-labels optional, per layer).
RenderResult composite_layers(const std::vector<cv::Mat>& layers, const std::vector<cv::Mat>& sublabels = {});

}  // namespace toonsynth
