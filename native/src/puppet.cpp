#include "toonsynth/puppet.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

namespace toonsynth {

namespace {

[[noreturn]] void bad(const std::string& what) { throw std::invalid_argument(what); }

// A template point must be finite and near the canvas: a joint may sit a little off it, but a point
// one canvas size or more away is a broken file (and would overflow the pixel lookups).
void check_template_point(const Eigen::Vector2d& q, int width, int height, const std::string& who) {
  const double mx = width, my = height;
  if (!q.allFinite() || q.x() < -mx || q.x() > 2 * mx || q.y() < -my || q.y() > 2 * my)
    bad(who + " (" + std::to_string(q.x()) + ", " + std::to_string(q.y()) + ") is not finite or lies more than a "
        "canvas size off the " + std::to_string(width) + "x" + std::to_string(height) + " canvas");
}

int find_root(std::vector<int>& parent, int i) {
  while (parent[i] != i) {
    parent[i] = parent[parent[i]];
    i = parent[i];
  }
  return i;
}

void unite(std::vector<int>& parent, int a, int b) {
  a = find_root(parent, a);
  b = find_root(parent, b);
  // The smaller index wins so vertex numbering does not depend on the union order.
  if (a < b) parent[b] = a;
  else if (b < a) parent[a] = b;
}

cv::Mat alpha_mask(const cv::Mat& rgba) {
  cv::Mat alpha;
  cv::extractChannel(rgba, alpha, 3);
  return alpha > 0;
}

// Bilinear sample at array coordinates (pixel centres at integers), zero outside the image.
cv::Vec4f sample_bilinear(const cv::Mat& img, double fx, double fy) {
  const int x = static_cast<int>(std::floor(fx)), y = static_cast<int>(std::floor(fy));
  const float ax = static_cast<float>(fx - x), ay = static_cast<float>(fy - y);
  auto at = [&](int yy, int xx) {
    return (xx < 0 || yy < 0 || xx >= img.cols || yy >= img.rows) ? cv::Vec4f(0, 0, 0, 0) : img.at<cv::Vec4f>(yy, xx);
  };
  return (at(y, x) * (1 - ax) + at(y, x + 1) * ax) * (1 - ay) + (at(y + 1, x) * (1 - ax) + at(y + 1, x + 1) * ax) * ay;
}

}  // namespace

void validate_puppet(const Puppet& p) {
  if (p.height <= 0 || p.width <= 0) bad("puppet: template canvas size must be positive");
  if (p.layers.empty()) bad("puppet: has no layers");
  for (const Layer& l : p.layers) {
    const std::string who = "layer '" + l.name + "'";
    if (l.rgba.type() != CV_8UC4) bad(who + ": image must be 8-bit RGBA");
    if (l.rgba.rows != p.height || l.rgba.cols != p.width)
      bad(who + ": image is " + std::to_string(l.rgba.cols) + "x" + std::to_string(l.rgba.rows) +
          ", the template canvas is " + std::to_string(p.width) + "x" + std::to_string(p.height));
    if (cv::countNonZero(alpha_mask(l.rgba)) == 0) bad(who + ": is empty (alpha is zero everywhere)");
    if (!l.labels.empty() && (l.labels.type() != CV_32S || l.labels.size() != l.rgba.size()))
      bad(who + ": sub-label map must be int32 of the template canvas size");
    for (const Attachment& a : l.attachments)
      if (a.joint < 0 || a.joint >= p.joint_count)
        bad(who + ": attachment to joint " + std::to_string(a.joint) + ", the rig has joints 0.." +
            std::to_string(p.joint_count - 1));
      else
        check_template_point(a.point, p.width, p.height, who + ": attachment to joint " + std::to_string(a.joint));
  }
  for (const Junction& j : p.junctions) {
    const int n = static_cast<int>(p.layers.size());
    if (j.layer_a < 0 || j.layer_a >= n || j.layer_b < 0 || j.layer_b >= n || j.layer_a == j.layer_b)
      bad("puppet: junction between layers " + std::to_string(j.layer_a) + " and " +
          std::to_string(j.layer_b) + " names a missing layer");
    const std::string who = "puppet: junction between layers " + std::to_string(j.layer_a) + " and " +
                            std::to_string(j.layer_b) + ": point";
    check_template_point(j.point_a, p.width, p.height, who);
    check_template_point(j.point_b, p.width, p.height, who);
  }
}

Points template_joints(const Puppet& puppet) {
  Points out = Points::Constant(puppet.joint_count, 2, std::numeric_limits<double>::quiet_NaN());
  std::vector<int> count(puppet.joint_count, 0);
  for (const Layer& l : puppet.layers)
    for (const Attachment& a : l.attachments) {
      if (a.joint < 0 || a.joint >= puppet.joint_count) continue;  // validate_puppet names these
      // The first point is taken as it is, the others added in order: the mean of the points as listed.
      if (count[a.joint]++ == 0) out.row(a.joint) = a.point.transpose();
      else out.row(a.joint) += a.point.transpose();
    }
  for (int j = 0; j < puppet.joint_count; ++j)
    if (count[j] > 0) out.row(j) /= double(count[j]);
  return out;
}

LatticeMesh build_lattice_mesh(const cv::Mat& rgba, int cell_size, int dilate_px, const std::string& name) {
  if (rgba.type() != CV_8UC4) bad("layer '" + name + "': image must be 8-bit RGBA");
  cv::Mat mask = alpha_mask(rgba);
  const cv::Rect bbox = cv::boundingRect(mask);
  if (bbox.area() == 0) bad("layer '" + name + "': is empty (alpha is zero everywhere)");
  if (dilate_px > 0)
    cv::dilate(mask, mask,
               cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * dilate_px + 1, 2 * dilate_px + 1)));
  const int s = cell_size > 0 ? cell_size : std::clamp(std::min(bbox.width, bbox.height) / 8, 6, 16);
  const cv::Rect grown = cv::boundingRect(mask);
  const int x0 = grown.x, y0 = grown.y;
  const int gw = (grown.width + s - 1) / s, gh = (grown.height + s - 1) / s;

  LatticeMesh mesh;
  mesh.cell_size = s;
  mesh.cell_of_pixel = cv::Mat(mask.size(), CV_32S, cv::Scalar(-1));
  std::vector<Eigen::Vector2i> cell_grid;  // grid square of each cell
  // Lattice expansion: one cell per 4-connected piece of the mask inside each grid square.
  for (int gy = 0; gy < gh; ++gy)
    for (int gx = 0; gx < gw; ++gx) {
      const cv::Rect sq = cv::Rect(x0 + gx * s, y0 + gy * s, s, s) & cv::Rect(0, 0, mask.cols, mask.rows);
      cv::Mat comp;
      const int n = cv::connectedComponents(mask(sq), comp, 4, CV_32S);
      const int first = static_cast<int>(cell_grid.size());
      for (int k = 1; k < n; ++k) cell_grid.emplace_back(gx, gy);
      for (int y = 0; y < sq.height; ++y)
        for (int x = 0; x < sq.width; ++x) {
          const int c = comp.at<int>(y, x);
          if (c > 0) mesh.cell_of_pixel.at<int>(sq.y + y, sq.x + x) = first + c - 1;
        }
    }
  const int ncells = static_cast<int>(cell_grid.size());
  mesh.cell_pixel_count.assign(ncells, 0);

  // Corner slots 4c+k (k: tl, tr, br, bl) merge where pixels of neighbouring cells touch.
  std::vector<int> parent(4 * ncells);
  std::iota(parent.begin(), parent.end(), 0);
  const cv::Mat& cp = mesh.cell_of_pixel;
  for (int y = 0; y < cp.rows; ++y)
    for (int x = 0; x < cp.cols; ++x) {
      const int a = cp.at<int>(y, x);
      if (a < 0) continue;
      ++mesh.cell_pixel_count[a];
      if (x + 1 < cp.cols && (x + 1 - x0) % s == 0) {
        const int b = cp.at<int>(y, x + 1);
        if (b >= 0) {
          unite(parent, 4 * a + 1, 4 * b + 0);
          unite(parent, 4 * a + 2, 4 * b + 3);
        }
      }
      if (y + 1 < cp.rows && (y + 1 - y0) % s == 0) {
        const int b = cp.at<int>(y + 1, x);
        if (b >= 0) {
          unite(parent, 4 * a + 3, 4 * b + 0);
          unite(parent, 4 * a + 2, 4 * b + 1);
        }
      }
    }
  std::vector<int> vertex_of_root(4 * ncells, -1);
  std::vector<Eigen::Vector2d> rest;
  mesh.cells.resize(ncells, 4);
  static const int corner_dx[4] = {0, 1, 1, 0}, corner_dy[4] = {0, 0, 1, 1};
  for (int c = 0; c < ncells; ++c)
    for (int k = 0; k < 4; ++k) {
      const int r = find_root(parent, 4 * c + k);
      if (vertex_of_root[r] < 0) {
        vertex_of_root[r] = static_cast<int>(rest.size());
        rest.emplace_back(x0 + (cell_grid[c].x() + corner_dx[k]) * s, y0 + (cell_grid[c].y() + corner_dy[k]) * s);
      }
      mesh.cells(c, k) = vertex_of_root[r];
    }
  mesh.rest.resize(static_cast<Eigen::Index>(rest.size()), 2);
  for (size_t v = 0; v < rest.size(); ++v) mesh.rest.row(static_cast<Eigen::Index>(v)) = rest[v].transpose();
  mesh.triangles.resize(2 * ncells, 3);
  for (int c = 0; c < ncells; ++c) {
    mesh.triangles.row(2 * c) << mesh.cells(c, 0), mesh.cells(c, 1), mesh.cells(c, 2);
    mesh.triangles.row(2 * c + 1) << mesh.cells(c, 0), mesh.cells(c, 2), mesh.cells(c, 3);
  }
  return mesh;
}

CellPoint locate(const LatticeMesh& mesh, const Eigen::Vector2d& p) {
  // NaN or a huge value would make the pixel index undefined and leave no nearest cell.
  if (!p.allFinite() || std::abs(p.x()) > 1e9 || std::abs(p.y()) > 1e9)
    bad("locate: point (" + std::to_string(p.x()) + ", " + std::to_string(p.y()) + ") is not a finite canvas point");
  if (mesh.cells.rows() == 0) bad("locate: the mesh has no cells");
  const int px = static_cast<int>(std::floor(p.x())), py = static_cast<int>(std::floor(p.y()));
  const cv::Mat& cp = mesh.cell_of_pixel;
  CellPoint at;
  if (px >= 0 && py >= 0 && px < cp.cols && py < cp.rows) at.cell = cp.at<int>(py, px);
  const double s = mesh.cell_size;
  if (at.cell < 0) {
    double best = std::numeric_limits<double>::infinity();
    for (int c = 0; c < mesh.cells.rows(); ++c) {
      const Eigen::Vector2d centre = mesh.rest.row(mesh.cells(c, 0)).transpose() + Eigen::Vector2d(s / 2, s / 2);
      const double d = (centre - p).squaredNorm();
      if (d < best) best = d, at.cell = c;
    }
  }
  const Eigen::Vector2d tl = mesh.rest.row(mesh.cells(at.cell, 0)).transpose();
  at.u = (p.x() - tl.x()) / s;
  at.v = (p.y() - tl.y()) / s;
  return at;
}

Eigen::Vector2d deform_point(const LatticeMesh& mesh, const Points& d, const CellPoint& at) {
  const auto c = mesh.cells.row(at.cell);
  const double u = at.u, v = at.v;
  return ((1 - u) * (1 - v) * d.row(c(0)) + u * (1 - v) * d.row(c(1)) + u * v * d.row(c(2)) +
          (1 - u) * v * d.row(c(3)))
      .transpose();
}

cv::Mat dense_map(const LatticeMesh& mesh, const Points& d) {
  return dense_map(mesh, d, cv::Rect(0, 0, mesh.cell_of_pixel.cols, mesh.cell_of_pixel.rows));
}

cv::Mat dense_map(const LatticeMesh& mesh, const Points& d, const cv::Rect& crop, double extend_px) {
  if (d.rows() != mesh.rest.rows()) bad("dense_map: deformed vertices do not match the mesh");
  const cv::Mat& cp = mesh.cell_of_pixel;
  if (crop.empty() || (crop & cv::Rect(0, 0, cp.cols, cp.rows)) != crop)
    bad("dense_map: crop (" + std::to_string(crop.x) + ", " + std::to_string(crop.y) + ", " + std::to_string(crop.width) +
        ", " + std::to_string(crop.height) + ") is empty or leaves the " + std::to_string(cp.cols) + " x " +
        std::to_string(cp.rows) + " canvas");
  if (!(extend_px >= 0)) bad("dense_map: extend_px must be >= 0, got " + std::to_string(extend_px));
  // The cell each crop pixel is mapped by: its own, or (within extend_px) its nearest covered pixel's,
  // looked for in the crop grown by the reach.
  cv::Mat cell_of = cp(crop);  // read only: a view of the mesh's own ids when nothing is extended
  if (extend_px > 0) {
    const int m = static_cast<int>(std::ceil(extend_px)) + 1;
    const cv::Rect outer = cv::Rect(crop.x - m, crop.y - m, crop.width + 2 * m, crop.height + 2 * m) &
                           cv::Rect(0, 0, cp.cols, cp.rows);
    cell_of = nearest_ids(cp(outer), extend_px)(crop - outer.tl());
  }
  cv::Mat map(crop.size(), CV_32FC2, cv::Scalar::all(std::numeric_limits<float>::quiet_NaN()));
  const double s = mesh.cell_size;
#pragma omp parallel for schedule(static)
  for (int i = 0; i < crop.height; ++i) {
    const int y = crop.y + i;
    const int* cell = cell_of.ptr<int>(i);
    cv::Vec2f* out = map.ptr<cv::Vec2f>(i);
    for (int j = 0; j < crop.width; ++j) {
      const int c = cell[j];
      if (c < 0) continue;
      const int x = crop.x + j;
      const Eigen::Vector2d tl = mesh.rest.row(mesh.cells(c, 0)).transpose();
      const Eigen::Vector2d q = deform_point(mesh, d, CellPoint{c, (x + 0.5 - tl.x()) / s, (y + 0.5 - tl.y()) / s});
      out[j] = cv::Vec2f(static_cast<float>(q.x()), static_cast<float>(q.y()));
    }
  }
  return map;
}

cv::Mat nearest_ids(const cv::Mat& ids, double reach) {
  if (ids.type() != CV_32SC1) bad("nearest_ids: ids must be an int32 image");
  const cv::Mat without = ids < 0;  // distanceTransform measures to the zero pixels: those with an id
  cv::Mat dist, labels;
  cv::distanceTransform(without, dist, labels, cv::DIST_L2, cv::DIST_MASK_5, cv::DIST_LABEL_PIXEL);
  std::vector<int> id_of_label(static_cast<size_t>(ids.total()) + 1, -1);
  for (int i = 0; i < ids.rows; ++i)
    for (int j = 0; j < ids.cols; ++j)
      if (ids.at<int>(i, j) >= 0) id_of_label[labels.at<int>(i, j)] = ids.at<int>(i, j);
  cv::Mat out(ids.size(), CV_32SC1);
  for (int i = 0; i < ids.rows; ++i)
    for (int j = 0; j < ids.cols; ++j)
      out.at<int>(i, j) = dist.at<float>(i, j) <= reach ? id_of_label[labels.at<int>(i, j)] : -1;
  return out;
}

cv::Mat render_layer(const LatticeMesh& mesh, const cv::Mat& rgba, const Points& d, int frame_h, int frame_w) {
  if (d.rows() != mesh.rest.rows()) bad("render_layer: deformed vertices do not match the mesh");
  if (rgba.type() != CV_8UC4) bad("render_layer: image must be 8-bit RGBA");
  // Premultiplied float copy so bilinear sampling does not bleed colour from transparent pixels.
  cv::Mat pm(rgba.size(), CV_32FC4);
  for (int y = 0; y < rgba.rows; ++y)
    for (int x = 0; x < rgba.cols; ++x) {
      const cv::Vec4b s = rgba.at<cv::Vec4b>(y, x);
      const float a = s[3] / 255.f;
      pm.at<cv::Vec4f>(y, x) = cv::Vec4f(s[0] / 255.f * a, s[1] / 255.f * a, s[2] / 255.f * a, a);
    }
  cv::Mat out(frame_h, frame_w, CV_32FC4, cv::Scalar::all(0));
  for (int t = 0; t < mesh.triangles.rows(); ++t) {
    Eigen::Vector2d p[3], r[3];
    for (int k = 0; k < 3; ++k) {
      p[k] = d.row(mesh.triangles(t, k)).transpose();
      r[k] = mesh.rest.row(mesh.triangles(t, k)).transpose();
    }
    const double area = (p[1] - p[0]).x() * (p[2] - p[0]).y() - (p[1] - p[0]).y() * (p[2] - p[0]).x();
    if (std::abs(area) < 1e-12) continue;
    const int xa = std::max(0, static_cast<int>(std::floor(std::min({p[0].x(), p[1].x(), p[2].x()}))));
    const int xb = std::min(frame_w - 1, static_cast<int>(std::ceil(std::max({p[0].x(), p[1].x(), p[2].x()}))));
    const int ya = std::max(0, static_cast<int>(std::floor(std::min({p[0].y(), p[1].y(), p[2].y()}))));
    const int yb = std::min(frame_h - 1, static_cast<int>(std::ceil(std::max({p[0].y(), p[1].y(), p[2].y()}))));
    for (int y = ya; y <= yb; ++y)
      for (int x = xa; x <= xb; ++x) {
        const Eigen::Vector2d q(x + 0.5, y + 0.5);
        double b[3];
        for (int k = 0; k < 3; ++k) {
          const Eigen::Vector2d& e0 = p[(k + 1) % 3];
          const Eigen::Vector2d& e1 = p[(k + 2) % 3];
          b[k] = ((e1 - e0).x() * (q - e0).y() - (e1 - e0).y() * (q - e0).x()) / area;
        }
        if (b[0] < -1e-9 || b[1] < -1e-9 || b[2] < -1e-9) continue;
        const Eigen::Vector2d src = b[0] * r[0] + b[1] * r[1] + b[2] * r[2];
        const cv::Vec4f v = sample_bilinear(pm, src.x() - 0.5, src.y() - 0.5);
        const float a = v[3];
        out.at<cv::Vec4f>(y, x) = a > 1e-6f ? cv::Vec4f(v[0] / a, v[1] / a, v[2] / a, a) : cv::Vec4f(0, 0, 0, 0);
      }
  }
  return out;
}

}  // namespace toonsynth
