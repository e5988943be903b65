// Rectification and residual elastic registration -> P_r (paper 3.1, after Glocker et al. 2008).
//
// Per layer, the coarse registration P_d gives a dense map D: template pixel -> frame position.
// rectify() pulls the frame layer back into template space through D (removing P_d); residual_field()
// finds the small elastic field u that is left, template(x) ~ rectified(x + u(x)); compose() gives
// the full map template -> frame, D(x + u(x)). Rectifying the frame through the composed map removes
// P_d and P_r and yields the rectified texture P_t.
//
// u is a hierarchical cubic B-spline free-form deformation (Glocker's parametrisation), fitted by
// Gauss-Newton on signed-distance images of the masks (plus sub-label regions) with a bending prior on
// the control grid, coarse to fine. See docs/elastic.md for the measured comparison with DeepFlow/DIS.
//
// Conventions: positions follow the project's pixel convention (pixel (i,j) centre at x=j+0.5,
// y=i+0.5, y down). A map is CV_32FC2 (x, y), NaN where invalid. A field is CV_32FC2 displacements in
// pixels. Everything works on crops: a crop of a map is self-contained (it holds absolute frame
// positions), and a field and the masks it was fitted on share one crop. residual_batch() crops
// each layer to its bounding box + margin itself and runs layers in parallel.
#pragma once

#include <opencv2/core.hpp>
#include <vector>

#include "toonsynth/progress.hpp"

namespace toonsynth::elastic {

enum class Interp { Linear, Nearest };

// frame_layer: H_f x W_f x C (C = 1..4; uint8, uint16, int32 or float32). map: H x W CV_32FC2 frame positions.
// Returns H x W x C in template space. Linear: bilinear, interpolating colour premultiplied by alpha when
// C is 2 or 4 (last channel = straight alpha). Nearest: for label maps. Pixels whose map is NaN or that
// fall outside the frame are 0 (alpha 0).
cv::Mat rectify(const cv::Mat& frame_layer, const cv::Mat& map, Interp interp = Interp::Linear);

// The identity map of an H x W crop whose top-left pixel is template pixel (top, left).
cv::Mat identity_map(int rows, int cols, int left = 0, int top = 0);

struct ResidualParams {
  double cells = 4;             // finest control grid: sqrt(bbox width * height) of the layer / cells ...
  double min_spacing = 8;       // ... but at least this many pixels between control points
  int levels = 3;               // control grids spacing * 2^(levels-1) ... spacing, coarse to fine
  int iterations = 2;           // Gauss-Newton iterations per level
  double band = 2;              // sigma (px) of the boundary band weight at the finest level (x2 per level)
  double bending = 0.003;       // bending energy per control point, relative to the mean data weight per point
  double robust = 1;            // Cauchy scale (px) of the distance residual: missing/occluded parts
  double sublabel_weight = 1;   // weight of sub-label boundaries relative to the layer boundary
  int sample_stride = 2;        // samples every sample_stride pixels of the band (x2 per level)
  int field_margin = 4;         // the field is kept within the template mask dilated by this (px)
  // Weight of the interior texture (luminance inside the layer, where the template is textured; see
  // residual_field) against the outline; 0 = outlines (and sub-labels) only.
  double texture_weight = 0.25;
};

// template_mask, rectified_mask: H x W alpha, uint8 / uint16 / float32, inside from half alpha up;
// anti-aliased alpha places the boundary to a fraction of a pixel.
// template_labels, rectified_labels: optional H x W sub-label maps (uint8/uint16/int32, 0 = none);
// each label present in the template is matched as its own region. template_luminance,
// rectified_luminance: optional H x W float32 straight luminance in [0, 1]; with texture_weight > 0 the
// interior is matched on them too, at textured template pixels away from the outline (a flat layer adds
// nothing). unseen: optional H x W float32, how much of each rectified pixel the frame does not show
// (covered by a layer in front); nothing is matched where it is 0.5 or more, and the field there follows
// from the seen pixels through the bending prior. Returns H x W CV_32FC2 field u, template(x) ~
// rectified(x + u(x)), 0 outside the template mask dilated by field_margin.
cv::Mat residual_field(const cv::Mat& template_mask, const cv::Mat& rectified_mask,
                       const ResidualParams& params = {}, const cv::Mat& template_labels = cv::Mat(),
                       const cv::Mat& rectified_labels = cv::Mat(), const cv::Mat& template_luminance = cv::Mat(),
                       const cv::Mat& rectified_luminance = cv::Mat(), const cv::Mat& unseen = cv::Mat());

// map(x + field(x)), bilinear in map; NaN where the map is invalid near that position.
cv::Mat compose(const cv::Mat& map, const cv::Mat& field);

// One layer of one exemplar frame: template masks in template space (H x W), frame images in frame
// space, and the map either full size (H x W) or a crop of it with its top-left at map_origin that
// covers the layer's crop (layer_crop(template_mask, crop_margin)); values outside that crop are not read.
struct LayerInput {
  cv::Mat map;               // D: CV_32FC2 over the canvas or a crop of it, NaN outside the layer
  cv::Point map_origin;      // template pixel of the map's top-left ((0, 0) for a full-size map)
  cv::Mat template_mask;     // H x W alpha of the template layer
  cv::Mat frame_layer;       // H_f x W_f x (2 or 4): this layer of the exemplar frame, alpha last
  cv::Mat template_labels;   // optional H x W sub-labels of the template layer
  cv::Mat frame_labels;      // optional H_f x W_f sub-labels of the frame layer
  cv::Mat template_layer;    // optional H x W template layer (the frame layer's channels and dtype): its texture
  cv::Mat frame_hidden;      // optional H_f x W_f CV_8U: frame pixels the layer does not show because a layer in
                             // front covers them (FrameRegistration::hidden); they say nothing about it
};

struct LayerResidual {
  cv::Rect crop;     // in template space; the other members are crops of this size
  cv::Mat field;     // P_r: u, CV_32FC2
  cv::Mat map;       // D(x + u(x)), CV_32FC2
  cv::Mat texture;   // P_t: frame layer rectified through the composed map
};

// The crop a layer is registered on: bounding box of the template mask + margin, clipped (the field
// is only needed there; the map may be valid beyond it).
cv::Rect layer_crop(const cv::Mat& template_mask, int margin);

// Rectify, fit the residual and compose for every layer; layers run in parallel (OpenMP), each one
// single-threaded, so results do not depend on the thread count.
std::vector<LayerResidual> residual_batch(const std::vector<LayerInput>& layers,
                                          const ResidualParams& params = {}, int crop_margin = 16,
                                          const Progress& progress = {});

}  // namespace toonsynth::elastic
