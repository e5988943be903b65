// Template puppet P (paper 3.1): layers in a shared template canvas, their
// attachments to canonical joints, junctions between layers, and one lattice mesh per layer.
#pragma once

#include <Eigen/Core>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "toonsynth/points.hpp"

namespace toonsynth {

// C x 4 cell corner indices (vertices and triangles: points.hpp).
using Cells = Eigen::Matrix<int, Eigen::Dynamic, 4, Eigen::RowMajor>;

// A layer is pinned to a canonical joint (index into the canonical joint table) at a template point.
struct Attachment {
  int joint = -1;
  Eigen::Vector2d point = Eigen::Vector2d::Zero();
};

// Two layers that must stay joined: point_a of layer_a coincides with point_b of layer_b.
struct Junction {
  int layer_a = -1, layer_b = -1;
  Eigen::Vector2d point_a = Eigen::Vector2d::Zero(), point_b = Eigen::Vector2d::Zero();
};

struct Layer {
  std::string name;
  cv::Mat rgba;    // H x W CV_8UC4, straight alpha, template canvas size
  cv::Mat labels;  // empty, or H x W CV_32S semantic sub-labels (0 = none)
  double depth = 0;  // larger = further back (drawn first)
  std::vector<Attachment> attachments;
};

struct Puppet {
  int height = 0, width = 0;  // template canvas
  std::vector<Layer> layers;
  std::vector<Junction> junctions;
  int joint_count = 18;  // size of the joint table attachments index into
};

// Throws std::invalid_argument naming the layer and the problem: wrong image size or type, empty
// layer, attachment to a joint outside [0, joint_count), junction to a missing layer, an attachment or
// junction point that is not finite or lies a canvas size or more off the canvas.
void validate_puppet(const Puppet& puppet);

// The puppet's template skeleton: joint_count x 2, each joint at the mean of the attachment points on it
// (layers in order, each layer's attachments in order), NaN where no layer is attached.
Points template_joints(const Puppet& puppet);

// Lattice mesh of one layer. Cells are axis-aligned squares of side cell_size in template space;
// lattice expansion gives each connected piece of the mask inside a grid square its own cell, and
// neighbouring cells share corner vertices only where their pixels touch, so strands never weld.
struct LatticeMesh {
  int cell_size = 0;
  Points rest;              // V x 2 rest positions (grid corners)
  Cells cells;              // C x 4 corner indices: top-left, top-right, bottom-right, bottom-left
  Triangles triangles;      // T = 2C: (tl, tr, br), (tl, br, bl): positive signed area in y-down coords
  cv::Mat cell_of_pixel;    // H x W CV_32S, cell index of each covered pixel, -1 outside
  std::vector<int> cell_pixel_count;  // covered pixels per cell
};

// cell_size <= 0 picks clamp(min(bbox)/8, 6, 16). `dilate_px` grows the alpha mask (alpha > 0)
// so the mesh covers the anti-aliased border. Throws std::invalid_argument on an empty mask.
LatticeMesh build_lattice_mesh(const cv::Mat& rgba, int cell_size = 0, int dilate_px = 2,
                               const std::string& name = "layer");

// The cell a template point belongs to (its pixel's cell, else the cell with the nearest centre)
// and its bilinear coordinates (u, v) in that cell (outside [0,1] when the point is off the mesh).
struct CellPoint {
  int cell = -1;
  double u = 0, v = 0;
};
CellPoint locate(const LatticeMesh& mesh, const Eigen::Vector2d& point);

// Position of a located point under deformed vertices (bilinear in the cell's four corners).
Eigen::Vector2d deform_point(const LatticeMesh& mesh, const Points& deformed, const CellPoint& at);

// Dense map of a deformed layer: for every template pixel x (centre (j+0.5, i+0.5)) covered by the
// mesh, its position D(x) in the frame, bilinear in its cell's four deformed corners; NaN elsewhere.
// H x W CV_32FC2 (x, y), the layout cv::remap takes (after subtracting 0.5 for pixel centres).
cv::Mat dense_map(const LatticeMesh& mesh, const Points& deformed);
// The same map over a crop of the template canvas only (crop.height x crop.width; the values are
// those of the full map inside the crop). extend_px > 0 also maps the pixels up to that far (L2)
// outside the mesh, each by the cell of its nearest covered pixel, extrapolated: a painted frame
// layer reaching past the deformed template is then pulled back whole. Throws std::invalid_argument
// when the crop is empty or leaves the canvas, or extend_px < 0.
cv::Mat dense_map(const LatticeMesh& mesh, const Points& deformed, const cv::Rect& crop, double extend_px = 0);

// Off-mesh reach, shared by dense_map's extension and the renderer's triangle locator: for an id image
// (CV_32S, -1 = no id: a cell or triangle index per pixel), the same image where every -1 pixel up to
// reach px (L2, 5x5 chamfer) from a pixel with an id takes the id of its nearest such pixel.
cv::Mat nearest_ids(const cv::Mat& ids, double reach);

// Forward render of a deformed layer into a frame_h x frame_w CV_32FC4 RGBA image (straight alpha,
// [0,1]); each triangle maps affinely, the template is sampled bilinearly.
cv::Mat render_layer(const LatticeMesh& mesh, const cv::Mat& rgba, const Points& deformed,
                     int frame_h, int frame_w);

}  // namespace toonsynth
