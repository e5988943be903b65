#include "toonsynth/target_frame.hpp"

#include <stdexcept>
#include <string>

#include "layer_checks.hpp"

namespace toonsynth {
using namespace layer_checks;

PaintedFrame painted_frame(const PuppetPoser& poser, const std::vector<cv::Mat>& frame_layers,
                           const std::vector<cv::Mat>& frame_labels, const std::vector<Points>& deformed,
                           const std::vector<cv::Rect>& crops, const std::vector<cv::Mat>& fields) {
  const size_t nl = poser.num_layers();
  if (frame_layers.size() != nl || deformed.size() != nl || crops.size() != nl)
    throw bad("PaintedFrame", "needs frame_layers, deformed and crops for each of the puppet's " + std::to_string(nl) + " layers");
  if (!frame_labels.empty() && frame_labels.size() != nl) throw bad("frame_labels", "needs one entry (or None) per layer");
  if (!fields.empty() && fields.size() != nl) throw bad("residuals", "needs one field per layer");
  for (size_t l = 0; l < nl; ++l) {
    if (frame_layers[l].size() != frame_layers[0].size())
      throw bad("frame_layers[" + std::to_string(l) + "]", "size differs from layer 0");
    if (!frame_labels.empty() && !frame_labels[l].empty() && frame_labels[l].size() != frame_layers[l].size())
      throw bad("frame_labels[" + std::to_string(l) + "]", "must be an (H, W) map of the layer image's size");
    if (!fields.empty() && fields[l].size() != crops[l].size())
      throw bad("residuals[" + std::to_string(l) + "]", "must have the crop's size");
  }
  PaintedFrame out;
  for (size_t l = 0; l < nl; ++l)
    out.layers.push_back(exemplar_layer(poser.layer(int(l)), frame_layers[l], frame_labels.empty() ? cv::Mat() : frame_labels[l],
                                        deformed[l], crops[l], fields.empty() ? cv::Mat() : fields[l]));
  return out;
}

TargetGuides target_guides(const PuppetPoser& poser, const VotedFrames& vote, const Points& target_joints,
                           const GuideOptions& options, const Progress& progress) {
  TargetGuides out;
  target_guides(poser, vote, target_joints, options, out, progress);
  return out;
}

void target_guides(const PuppetPoser& poser, const VotedFrames& vote, const Points& target_joints,
                   const GuideOptions& options, TargetGuides& out, const Progress& progress) {
  const int nl = poser.num_layers();
  const int ne = static_cast<int>(vote.weights.size());
  if (ne == 0) throw bad("vote", "empty vote (no source frames for this target frame)");
  check_blend_weights(vote.weights, "vote.weights");
  if (!vote.layer_weights.empty()) {
    if (int(vote.layer_weights.size()) != nl)
      throw bad("vote.layer_weights", "has " + std::to_string(vote.layer_weights.size()) + " layers, the puppet has " +
                                          std::to_string(nl));
    for (int l = 0; l < nl; ++l) {
      if (int(vote.layer_weights[l].size()) != ne)
        throw bad("vote.layer_weights", "needs one weight per voted frame (" + std::to_string(ne) + ") for each layer");
      check_blend_weights(vote.layer_weights[l], "vote.layer_weights");
    }
  }
  auto weights_of = [&](int l) -> const std::vector<double>& {
    return vote.layer_weights.empty() ? vote.weights : vote.layer_weights[l];
  };
  if (options.size.width <= 0 || options.size.height <= 0) throw bad("size", "output size must be positive");
  const bool blend_shape = options.mode != BlendMode::SkeletonOnly;
  const bool blend_residual = options.mode == BlendMode::ArapBlendResidual || options.mode == BlendMode::Full;
  const bool blend_texture = options.mode == BlendMode::Full;
  auto check_per_layer = [&](size_t n, const char* name) {
    if (int(n) != nl) throw bad(name, "has " + std::to_string(n) + " layers, the puppet has " + std::to_string(nl));
  };
  if (blend_shape) {
    check_per_layer(vote.meshes.size(), "vote.meshes");
    if (int(vote.source_joints.size()) != ne)
      throw bad("vote.source_joints", "needs one skeleton per voted frame (" + std::to_string(ne) + ")");
  }
  if (blend_residual) check_per_layer(vote.residuals.size(), "vote.residuals");
  const bool sampled = blend_texture && !vote.exemplars.empty();  // P_t sampled from the painted layers
  if (sampled) check_per_layer(vote.exemplars.size(), "vote.exemplars");
  else if (blend_texture) check_per_layer(vote.textures.size(), "vote.textures");
  const bool cropped = !vote.crops.empty();
  if (cropped) check_per_layer(vote.crops.size(), "vote.crops");
  std::vector<int> order = options.draw_order;
  if (order.empty())
    for (int l = 0; l < nl; ++l) order.push_back(l);
  if (int(order.size()) != nl) throw bad("draw_order", "must list every layer once");
  {
    std::vector<char> seen(nl, 0);
    for (int l : order) {
      if (l < 0 || l >= nl || seen[l]) throw bad("draw_order", "must list every layer once");
      seen[l] = 1;
    }
  }

  std::vector<Points> local(nl);
  out.textures.resize(nl);
  out.residuals.resize(nl);
  out.rois.resize(nl);
  std::vector<std::vector<Similarity2>> layer_to_local(nl);
  for (int l = 0; l < nl; ++l) {
    const cv::Size expected = cropped ? vote.crops[l].size() : poser.layer(l).texture.size();
    if (sampled) {
      if (int(vote.exemplars[l].size()) != ne)
        throw bad("vote.exemplars[" + std::to_string(l) + "]", "needs one painted layer per voted frame (" + std::to_string(ne) + ")");
      for (const ExemplarLayer& ex : vote.exemplars[l]) {
        check_rgba(ex.image, "vote.exemplars[" + std::to_string(l) + "].image");
        if (ex.map.type() != CV_32FC2 || ex.map.size() != expected)
          throw bad("vote.exemplars[" + std::to_string(l) + "].map",
                    cropped ? "maps must be float32 (H, W, 2) of the layer crop's size" : "maps must be float32 (H, W, 2) of the template's size");
      }
    } else if (blend_texture)
      for (const cv::Mat& t : vote.textures[l])
        if (t.size() != expected)
          throw bad("vote.textures[" + std::to_string(l) + "]",
                    cropped ? "textures must have the layer crop's size" : "textures must have the template texture's size");
    if (blend_residual)
      for (const cv::Mat& r : vote.residuals[l])
        if (cropped && r.size() != expected)
          throw bad("vote.residuals[" + std::to_string(l) + "]", "residual fields must have the layer crop's size");
    if (!blend_shape) continue;
    if (int(vote.meshes[l].size()) != ne)
      throw bad("vote.meshes[" + std::to_string(l) + "]", "needs one mesh per voted frame (" + std::to_string(ne) + ")");
    for (int k = 0; k < ne; ++k) layer_to_local[l].push_back(poser.to_local(l, vote.source_joints[k]));
  }
  progress.throw_if_cancelled();
  std::string error;
#pragma omp parallel for schedule(dynamic)
  for (int l = 0; l < nl; ++l) {
    try {
      const PuppetLayer& layer = poser.layer(l);
      local[l] = blend_shape ? poser.solver(l).blend(vote.meshes[l], weights_of(l), layer_to_local[l]) : layer.rest;
      // Cropped inputs are blended whole: the crop is then the blended images' template rectangle.
      out.rois[l] = cropped ? vote.crops[l] : mesh_roi(layer.rest, layer.texture.size(), 2);
      const cv::Rect blend_roi = cropped ? cv::Rect() : out.rois[l];
      if (blend_residual) blend_fields(vote.residuals[l], weights_of(l), blend_roi, out.residuals[l]);
      else out.residuals[l].release();
      if (blend_texture && !sampled) blend_textures(vote.textures[l], weights_of(l), blend_roi, out.textures[l]);
      else out.textures[l].release();
    } catch (const std::exception& e) {
#pragma omp critical
      if (error.empty()) error = "layer " + std::to_string(l) + ": " + e.what();
    }
  }
  if (!error.empty()) throw std::invalid_argument(error);
  progress.report(0.4);
  progress.throw_if_cancelled();

  if (blend_shape) {
    const PoseOffsets offsets = poser.blend_offsets(vote.meshes, vote.source_joints, vote.weights);
    out.posed = poser.pose(local, target_joints, &offsets);
  } else {
    out.posed = poser.pose(local, target_joints);
  }
  progress.report(0.5);
  progress.throw_if_cancelled();

  std::vector<LayerDraw> draws;
  for (int l : order) {
    LayerDraw d;
    d.rest = &poser.layer(l).rest;
    d.triangles = &poser.layer(l).triangles;
    d.posed = out.posed[l];
    d.texture = blend_texture && !sampled ? out.textures[l] : poser.layer(l).texture;
    d.texture_origin = blend_texture && !sampled ? out.rois[l].tl() : cv::Point(0, 0);
    d.grid = out.rois[l];
    if (sampled)
      for (int k = 0; k < ne; ++k) {
        d.exemplars.push_back(&vote.exemplars[l][k]);
        d.exemplar_weights.push_back(weights_of(l)[k]);
      }
    d.residual = out.residuals[l];
    d.residual_origin = out.rois[l].tl();
    d.sublabels = poser.layer(l).sublabels;
    d.layer_index = l;
    draws.push_back(std::move(d));
  }
  render_layers(draws, options.size, out.render);
  progress.report(0.7);
  progress.throw_if_cancelled();
  segmentation_guide(out.render.labels, out.seg);
  appearance_guide(out.render.rgba, out.render.labels, options.sigma_space, out.app);
  progress.report(1.0);
}

}  // namespace toonsynth
