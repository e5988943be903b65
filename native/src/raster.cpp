#include "toonsynth/raster.hpp"

#include <Eigen/Dense>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

#include "layer_checks.hpp"
#include "toonsynth/puppet.hpp"

namespace toonsynth {
using namespace layer_checks;
namespace {

// Straight RGBA texel as premultiplied float, zero outside the image.
inline cv::Vec4f premultiplied_texel(const cv::Mat& tex, int i, int j) {
  if (i < 0 || j < 0 || i >= tex.rows || j >= tex.cols) return cv::Vec4f(0, 0, 0, 0);
  cv::Vec4f p;
  if (tex.depth() == CV_8U) {
    const cv::Vec4b q = tex.ptr<cv::Vec4b>(i)[j];
    p = cv::Vec4f(q[0], q[1], q[2], q[3]) * (1.0f / 255.0f);
  } else {
    p = tex.ptr<cv::Vec4f>(i)[j];
  }
  return cv::Vec4f(p[0] * p[3], p[1] * p[3], p[2] * p[3], p[3]);
}

inline float texel_alpha(const cv::Mat& tex, int i, int j) {
  if (i < 0 || j < 0 || i >= tex.rows || j >= tex.cols) return 0.0f;
  return tex.depth() == CV_8U ? tex.ptr<cv::Vec4b>(i)[j][3] * (1.0f / 255.0f) : tex.ptr<cv::Vec4f>(i)[j][3];
}

// Bilinear premultiplied sample of an image whose pixel (0, 0) sits at `origin` (template or frame
// pixels; centres at +0.5); zero outside.
inline cv::Vec4f sample_premultiplied(const cv::Mat& img, cv::Point origin, double x, double y) {
  const double fx = x - origin.x - 0.5, fy = y - origin.y - 0.5;
  const int j = static_cast<int>(std::floor(fx)), i = static_cast<int>(std::floor(fy));
  const float ax = static_cast<float>(fx - j), ay = static_cast<float>(fy - i);
  if (img.depth() == CV_8U && i >= 0 && j >= 0 && i + 1 < img.rows && j + 1 < img.cols) {
    // The usual case, all four texels inside an 8-bit painted layer: one bounds test, no branches.
    const uchar* p0 = img.ptr<uchar>(i) + 4 * j;
    const uchar* p1 = p0 + img.step[0];
    const float w00 = (1 - ax) * (1 - ay) * (1.0f / 255.0f), w01 = ax * (1 - ay) * (1.0f / 255.0f);
    const float w10 = (1 - ax) * ay * (1.0f / 255.0f), w11 = ax * ay * (1.0f / 255.0f);
    const float a00 = w00 * p0[3], a01 = w01 * p0[7], a10 = w10 * p1[3], a11 = w11 * p1[7];
    cv::Vec4f out;
    for (int c = 0; c < 3; ++c)
      out[c] = (a00 * p0[c] + a01 * p0[4 + c] + a10 * p1[c] + a11 * p1[4 + c]) * (1.0f / 255.0f);
    out[3] = a00 + a01 + a10 + a11;
    return out;
  }
  return (premultiplied_texel(img, i, j) * (1 - ax) + premultiplied_texel(img, i, j + 1) * ax) * (1 - ay) +
         (premultiplied_texel(img, i + 1, j) * (1 - ax) + premultiplied_texel(img, i + 1, j + 1) * ax) * ay;
}

// Opaque stays exactly opaque (the weights sum to 1 only up to rounding), so nothing under an opaque
// layer leaks into its pixels.
inline cv::Vec4f snap_opaque(const cv::Vec4f& p) {
  return p[3] > 1 - 1e-5f ? cv::Vec4f(p[0] / p[3], p[1] / p[3], p[2] / p[3], 1.0f) : p;
}

inline cv::Vec2f field_texel(const cv::Mat& f, int i, int j) {
  if (i < 0 || j < 0 || i >= f.rows || j >= f.cols) return cv::Vec2f(0, 0);
  const cv::Vec2f v = f.ptr<cv::Vec2f>(i)[j];
  return (std::isfinite(v[0]) && std::isfinite(v[1])) ? v : cv::Vec2f(0, 0);
}

Eigen::Vector2d sample_field(const cv::Mat& f, cv::Point origin, const Eigen::Vector2d& p) {
  const double fx = p.x() - origin.x - 0.5, fy = p.y() - origin.y - 0.5;
  const int j = static_cast<int>(std::floor(fx)), i = static_cast<int>(std::floor(fy));
  const float ax = static_cast<float>(fx - j), ay = static_cast<float>(fy - i);
  const cv::Vec2f v = (field_texel(f, i, j) * (1 - ax) + field_texel(f, i, j + 1) * ax) * (1 - ay) +
                      (field_texel(f, i + 1, j) * (1 - ax) + field_texel(f, i + 1, j + 1) * ax) * ay;
  return Eigen::Vector2d(v[0], v[1]);
}

}  // namespace

int label_id(int layer, int sublabel) {
  if (layer < 0 || layer > 31) throw bad("layer", "index " + std::to_string(layer) + " outside 0..31 (label palette)");
  if (sublabel < 0 || sublabel > 14)
    throw bad("sublabels", "value " + std::to_string(sublabel) + " outside 0..14 (label palette)");
  return 1 + 16 * layer + sublabel;
}

namespace {

// Which rest triangle holds a template point: an id image of the rest mesh at pixel resolution
// (first triangle in mesh order per pixel centre), checked with exact barycentrics around the pixel.
// Off the mesh, up to kReach px away, a point takes the affine map of the nearest triangle: the
// residual and the layer crop reach a little past the lattice, and painted pixels there would
// otherwise be holes in every render of the layer.
class TriangleLocator {
 public:
  static constexpr int kReach = 32;
  TriangleLocator(const Points& rest, const Triangles& triangles) : rest_(rest), tri_(triangles) {
    const Eigen::RowVector2d lo = rest.colwise().minCoeff(), hi = rest.colwise().maxCoeff();
    box_ = cv::Rect(cv::Point(int(std::floor(lo.x())) - 1 - kReach, int(std::floor(lo.y())) - 1 - kReach),
                    cv::Point(int(std::ceil(hi.x())) + 2 + kReach, int(std::ceil(hi.y())) + 2 + kReach));
    ids_.create(box_.size(), CV_32SC1);
    ids_.setTo(cv::Scalar(-1));
    inverse_.resize(triangles.rows());
    for (Eigen::Index t = 0; t < triangles.rows(); ++t) {
      const Eigen::Vector2d p0 = rest.row(triangles(t, 0)).transpose();
      Eigen::Matrix2d e;
      e.col(0) = rest.row(triangles(t, 1)).transpose() - p0;
      e.col(1) = rest.row(triangles(t, 2)).transpose() - p0;
      inverse_[t] = std::abs(e.determinant()) < 1e-12 ? Eigen::Matrix2d::Zero() : Eigen::Matrix2d(e.inverse());
      if (inverse_[t].isZero()) continue;
      double x0 = p0.x(), x1 = p0.x(), y0 = p0.y(), y1 = p0.y();
      for (int k = 1; k < 3; ++k) {
        x0 = std::min(x0, rest(triangles(t, k), 0)), x1 = std::max(x1, rest(triangles(t, k), 0));
        y0 = std::min(y0, rest(triangles(t, k), 1)), y1 = std::max(y1, rest(triangles(t, k), 1));
      }
      for (int i = int(std::floor(y0 - 0.5)); i <= int(std::ceil(y1 - 0.5)); ++i)
        for (int j = int(std::floor(x0 - 0.5)); j <= int(std::ceil(x1 - 0.5)); ++j) {
          const int r = i - box_.y, c = j - box_.x;
          if (r < 0 || c < 0 || r >= ids_.rows || c >= ids_.cols || ids_.at<int>(r, c) >= 0) continue;
          Eigen::Vector3d w;
          weights(int(t), Eigen::Vector2d(j + 0.5, i + 0.5), w);
          if (w.minCoeff() >= -1e-9) ids_.at<int>(r, c) = int(t);
        }
    }
    nearest_ = nearest_ids(ids_, kReach);  // the nearest covered pixel's triangle for every other pixel
  }

  // The triangle holding p (or, off the mesh, the nearest triangle with its affine map extended) and
  // p's barycentric weights in it; false when no triangle is within kReach px.
  bool locate(const Eigen::Vector2d& p, int& triangle, Eigen::Vector3d& w) const {
    const int c0 = int(std::floor(p.x())) - box_.x, r0 = int(std::floor(p.y())) - box_.y;
    int fallback = -1;
    double fallback_score = -std::numeric_limits<double>::infinity();
    static const int order[9][2] = {{0, 0}, {0, -1}, {0, 1}, {-1, 0}, {1, 0}, {-1, -1}, {-1, 1}, {1, -1}, {1, 1}};
    for (const auto& o : order) {
      const int r = r0 + o[0], c = c0 + o[1];
      if (r < 0 || c < 0 || r >= ids_.rows || c >= ids_.cols) continue;
      const int t = ids_.at<int>(r, c);
      if (t < 0) continue;
      Eigen::Vector3d b;
      weights(t, p, b);
      if (b.minCoeff() >= -1e-9) {
        triangle = t, w = b;
        return true;
      }
      if (b.minCoeff() > fallback_score) fallback_score = b.minCoeff(), fallback = t;
    }
    if (fallback < 0 && r0 >= 0 && c0 >= 0 && r0 < nearest_.rows && c0 < nearest_.cols) fallback = nearest_.at<int>(r0, c0);
    if (fallback < 0) return false;
    triangle = fallback;
    weights(fallback, p, w);
    return true;
  }

 private:
  void weights(int t, const Eigen::Vector2d& p, Eigen::Vector3d& w) const {
    const Eigen::Vector2d b = inverse_[t] * (p - rest_.row(tri_(t, 0)).transpose());
    w = Eigen::Vector3d(1 - b.x() - b.y(), b.x(), b.y());
  }
  const Points& rest_;
  const Triangles& tri_;
  std::vector<Eigen::Matrix2d> inverse_;
  cv::Rect box_;
  cv::Mat ids_;      // the triangle holding each pixel centre, -1 off the mesh
  cv::Mat nearest_;  // the nearest triangle within kReach px, -1 beyond
};

void composed_map_into(const TriangleLocator& locator, const Triangles& triangles, const Points& deformed,
                       cv::Rect grid, const cv::Mat& field, cv::Point field_origin, cv::Mat& out) {
  out.create(grid.size(), CV_32FC2);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int i = 0; i < grid.height; ++i) {
    cv::Vec2f* o = out.ptr<cv::Vec2f>(i);
    for (int j = 0; j < grid.width; ++j) {
      Eigen::Vector2d x(grid.x + j + 0.5, grid.y + i + 0.5);
      if (!field.empty()) x += sample_field(field, field_origin, x);
      int t;
      Eigen::Vector3d w;
      if (!locator.locate(x, t, w)) {
        o[j] = cv::Vec2f(nan, nan);
        continue;
      }
      const Eigen::Vector2d y = w[0] * deformed.row(triangles(t, 0)).transpose() +
                                w[1] * deformed.row(triangles(t, 1)).transpose() +
                                w[2] * deformed.row(triangles(t, 2)).transpose();
      o[j] = cv::Vec2f(float(y.x()), float(y.y()));
    }
  }
}

void check_mesh(const Points& rest, const Triangles& triangles, const Points& deformed,
                const std::string& name) {
  if (deformed.rows() != rest.rows() || !deformed.allFinite())
    throw bad(name, "posed mesh must be finite with the rest mesh's " + std::to_string(rest.rows()) + " vertices");
  for (Eigen::Index t = 0; t < triangles.rows(); ++t)
    for (int k = 0; k < 3; ++k)
      if (triangles(t, k) < 0 || triangles(t, k) >= rest.rows()) throw bad(name, "triangle index out of range");
}

// Integral image (CV_32S, one row and column larger) of an RGBA image's pixels with alpha > 0.
cv::Mat painted_pixel_sum(const cv::Mat& rgba) {
  cv::Mat alpha, sum;
  cv::extractChannel(rgba, alpha, 3);
  cv::integral(alpha > 0, sum, CV_32S);
  return sum;
}

// One layer drawn into its own buffer over `box` (output pixels): premultiplied colour and label.
struct LayerImage {
  cv::Rect box;
  cv::Mat rgba;    // CV_32FC4 premultiplied
  cv::Mat labels;  // CV_32SC1
};

void draw_layer(const LayerDraw& L, cv::Size size, LayerImage& img) {
  const Triangles& tri = *L.triangles;
  const cv::Rect grid = L.grid.empty() ? mesh_roi(*L.rest, cv::Size(1 << 20, 1 << 20), 1) : L.grid;
  const TriangleLocator locator(*L.rest, tri);
  cv::Mat map;
  composed_map_into(locator, tri, L.posed, grid, L.residual, L.residual_origin, map);
  // Output box of the moved grid.
  double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
  for (int i = 0; i < map.rows; ++i)
    for (const cv::Vec2f* m = map.ptr<cv::Vec2f>(i), *e = m + map.cols; m != e; ++m)
      if (std::isfinite((*m)[0])) x0 = std::min<double>(x0, (*m)[0]), x1 = std::max<double>(x1, (*m)[0]),
                                  y0 = std::min<double>(y0, (*m)[1]), y1 = std::max<double>(y1, (*m)[1]);
  img.box = x0 > x1 ? cv::Rect() : cv::Rect(cv::Point(int(std::floor(x0)) - 1, int(std::floor(y0)) - 1),
                                            cv::Point(int(std::ceil(x1)) + 2, int(std::ceil(y1)) + 2)) &
                                       cv::Rect(cv::Point(0, 0), size);
  if (img.box.empty()) return;
  img.rgba.create(img.box.size(), CV_32FC4);
  img.rgba.setTo(cv::Scalar::all(0));
  img.labels.create(img.box.size(), CV_32SC1);
  img.labels.setTo(cv::Scalar(0));
  cv::Mat best(img.box.size(), CV_32FC1, cv::Scalar(-1.0f));  // alpha of the sample kept per pixel
  const int ne = static_cast<int>(L.exemplars.size());
  // Sub-labels from the heaviest exemplar (the first on a tie) when it has its own.
  int label_source = -1;
  for (int e = 0; e < ne; ++e)
    if (label_source < 0 || L.exemplar_weights[e] > L.exemplar_weights[label_source]) label_source = e;
  // Without its own sub-labels the frame's guide has none (composite_layers), so the target's has none either.
  const bool exemplar_labels = label_source >= 0 && !L.exemplars[label_source]->sublabels.empty();
  // Sample at the grid triangle with corners (ia, ja), (ib, jb), (ic, jc) and weights w.
  // An exemplar's image of the point with weights w in the grid triangle (ci, cj): its own map at the
  // three corners, interpolated alike (so at a frame's own pose, exactly the output pixel). False where
  // its map has no value at a corner.
  auto image_of = [](const ExemplarLayer& ex, const int (&ci)[3], const int (&cj)[3], const Eigen::Vector3d& w,
                     double& yx, double& yy) {
    yx = yy = 0;
    for (int k = 0; k < 3; ++k) {
      const cv::Vec2f m = ex.map.ptr<cv::Vec2f>(ci[k])[cj[k]];
      if (!std::isfinite(m[0])) return false;
      yx += w[k] * m[0], yy += w[k] * m[1];
    }
    return true;
  };
  auto shade = [&](const int (&ci)[3], const int (&cj)[3], const Eigen::Vector3d& w, const Eigen::Vector2d& x) {
    if (ne == 0) return snap_opaque(sample_premultiplied(L.texture, L.texture_origin, x.x(), x.y()));
    cv::Vec4f c(0, 0, 0, 0);
    double yx, yy;
    for (int e = 0; e < ne; ++e)
      if (image_of(*L.exemplars[e], ci, cj, w, yx, yy))
        c += sample_premultiplied(L.exemplars[e]->image, L.exemplars[e]->origin, yx, yy) * float(L.exemplar_weights[e]);
    return snap_opaque(c);
  };
  // Quads that can only show transparent samples are skipped (exact tests, so the output is unchanged):
  // with a texture, a sample inside a grid quad reads exactly its four corner texels; with exemplars, a
  // sample reads the painted layer inside the box of the quad's corner images (+1 px of bilinear taps),
  // which an integral image of the painted pixels answers in four reads.
  std::vector<cv::Mat> local_sums(ne);  // for exemplar layers built by hand, without their painted_sum
  std::vector<const cv::Mat*> painted_sum(ne);
  for (int e = 0; e < ne; ++e) {
    painted_sum[e] = &L.exemplars[e]->painted_sum;
    if (painted_sum[e]->empty()) painted_sum[e] = &(local_sums[e] = painted_pixel_sum(L.exemplars[e]->image));
  }
  auto quad_empty = [&](int i, int j) {
    if (ne == 0) {
      for (int di = 0; di < 2; ++di)
        for (int dj = 0; dj < 2; ++dj)
          if (texel_alpha(L.texture, grid.y + i + di - L.texture_origin.y, grid.x + j + dj - L.texture_origin.x) > 0)
            return false;
      return true;
    }
    for (int e = 0; e < ne; ++e) {
      const ExemplarLayer& ex = *L.exemplars[e];
      float x0 = 1e30f, x1 = -1e30f, y0 = 1e30f, y1 = -1e30f;
      for (int di = 0; di < 2; ++di)
        for (int dj = 0; dj < 2; ++dj) {
          const cv::Vec2f m = ex.map.ptr<cv::Vec2f>(i + di)[j + dj];
          if (!std::isfinite(m[0])) continue;  // this exemplar gives nothing at that corner
          x0 = std::min(x0, m[0]), x1 = std::max(x1, m[0]), y0 = std::min(y0, m[1]), y1 = std::max(y1, m[1]);
        }
      if (x0 > x1) continue;
      // Texels read by bilinear samples at frame positions in [x0, x1] x [y0, y1] (centres at +0.5).
      const cv::Mat& sum = *painted_sum[e];
      const int c0 = std::max(0, int(std::floor(x0 - 0.5f)) - ex.origin.x), c1 = std::min(sum.cols - 1, int(std::floor(x1 - 0.5f)) + 2 - ex.origin.x);
      const int r0 = std::max(0, int(std::floor(y0 - 0.5f)) - ex.origin.y), r1 = std::min(sum.rows - 1, int(std::floor(y1 - 0.5f)) + 2 - ex.origin.y);
      if (c0 >= c1 || r0 >= r1) continue;
      if (sum.at<int>(r1, c1) - sum.at<int>(r0, c1) - sum.at<int>(r1, c0) + sum.at<int>(r0, c0) > 0) return false;
    }
    return true;
  };
  for (int i = 0; i + 1 < map.rows; ++i) {
    const cv::Vec2f* m0 = map.ptr<cv::Vec2f>(i);
    const cv::Vec2f* m1 = map.ptr<cv::Vec2f>(i + 1);
    for (int j = 0; j + 1 < map.cols; ++j) {
      if (quad_empty(i, j)) continue;
      // Two triangles per grid quad: (00, 01, 11) and (00, 11, 10) as (row, col) offsets.
      for (int half = 0; half < 2; ++half) {
        const int ci[3] = {i, half ? i + 1 : i, i + 1};
        const int cj[3] = {j, j + 1, half ? j : j + 1};
        const cv::Vec2f q[3] = {m0[j], half ? m1[j + 1] : m0[j + 1], half ? m1[j] : m1[j + 1]};
        if (!(std::isfinite(q[0][0]) && std::isfinite(q[1][0]) && std::isfinite(q[2][0]))) continue;
        Eigen::Matrix2d e;
        e << q[1][0] - q[0][0], q[2][0] - q[0][0], q[1][1] - q[0][1], q[2][1] - q[0][1];
        const double det = e.determinant();
        if (std::abs(det) < 1e-12) continue;
        const Eigen::Matrix2d inv = e.inverse();
        const int px0 = std::max(img.box.x, int(std::floor(std::min({q[0][0], q[1][0], q[2][0]}) - 0.5f)));
        const int px1 = std::min(img.box.br().x - 1, int(std::ceil(std::max({q[0][0], q[1][0], q[2][0]}) - 0.5f)));
        const int py0 = std::max(img.box.y, int(std::floor(std::min({q[0][1], q[1][1], q[2][1]}) - 0.5f)));
        const int py1 = std::min(img.box.br().y - 1, int(std::ceil(std::max({q[0][1], q[1][1], q[2][1]}) - 0.5f)));
        for (int py = py0; py <= py1; ++py)
          for (int px = px0; px <= px1; ++px) {
            const Eigen::Vector2d b = inv * Eigen::Vector2d(px + 0.5 - q[0][0], py + 0.5 - q[0][1]);
            const Eigen::Vector3d w(1 - b.x() - b.y(), b.x(), b.y());
            // Closed test with a small tolerance: shared edges are covered by both sides, no cracks.
            if (w.minCoeff() < -1e-9) continue;
            const double tx = grid.x + 0.5 + cj[0] * w[0] + cj[1] * w[1] + cj[2] * w[2];
            const double ty = grid.y + 0.5 + ci[0] * w[0] + ci[1] * w[1] + ci[2] * w[2];
            const int r = py - img.box.y, c = px - img.box.x;
            float& kept = best.ptr<float>(r)[c];
            // A covered pixel keeps its first sample unless a later one is more opaque (folds).
            if (kept >= 1.0f) continue;
            const cv::Vec4f col = shade(ci, cj, w, Eigen::Vector2d(tx, ty));
            if (col[3] <= kept) continue;
            kept = col[3];
            img.rgba.ptr<cv::Vec4f>(r)[c] = col;
            int& lab = img.labels.ptr<int>(r)[c];
            lab = 0;
            if (col[3] >= 0.5f) {
              int sub = 0;
              double yx, yy;
              if (exemplar_labels && image_of(*L.exemplars[label_source], ci, cj, w, yx, yy)) {
                const ExemplarLayer& ex = *L.exemplars[label_source];
                const int si = int(std::floor(yy)) - ex.origin.y, sj = int(std::floor(yx)) - ex.origin.x;
                if (si >= 0 && sj >= 0 && si < ex.sublabels.rows && sj < ex.sublabels.cols) sub = ex.sublabels.ptr<uchar>(si)[sj];
              } else if (ne == 0) {
                const int si = int(std::floor(ty)), sj = int(std::floor(tx));
                if (!L.sublabels.empty() && si >= 0 && sj >= 0 && si < L.sublabels.rows && sj < L.sublabels.cols)
                  sub = L.sublabels.ptr<uchar>(si)[sj];
              }
              lab = 1 + 16 * L.layer_index + std::min(sub, 14);  // clamped: not rescanned per frame
            }
          }
      }
    }
  }
}

}  // namespace

cv::Mat composed_map(const Points& rest, const Triangles& triangles, const Points& deformed,
                     cv::Rect grid, const cv::Mat& field, cv::Point field_origin) {
  check_mesh(rest, triangles, deformed, "deformed");
  if (grid.width <= 0 || grid.height <= 0) throw bad("grid", "must be a non-empty rectangle");
  if (!field.empty() && field.type() != CV_32FC2) throw bad("field", "must be H x W x 2 float32");
  const TriangleLocator locator(rest, triangles);
  cv::Mat out;
  composed_map_into(locator, triangles, deformed, grid, field, field_origin, out);
  return out;
}

ExemplarLayer exemplar_layer(const PuppetLayer& layer, const cv::Mat& frame_layer, const cv::Mat& frame_sublabels,
                             const Points& deformed, cv::Rect crop, const cv::Mat& field) {
  check_rgba(frame_layer, "frame_layer");
  if (!frame_sublabels.empty() && (frame_sublabels.channels() != 1 || frame_sublabels.size() != frame_layer.size()))
    throw bad("frame_sublabels", "must be one channel, the size of the frame layer");
  if (!field.empty() && field.size() != crop.size()) throw bad("field", "must have the crop's size");
  ExemplarLayer ex;
  ex.map = composed_map(layer.rest, layer.triangles, deformed, crop, field, crop.tl());
  cv::Mat alpha;
  cv::extractChannel(frame_layer, alpha, 3);
  const cv::Rect painted = cv::boundingRect(alpha > 0);
  const cv::Rect box = painted.empty() ? cv::Rect(0, 0, 1, 1)
                                       : (painted + cv::Size(2, 2) - cv::Point(1, 1)) & cv::Rect(cv::Point(0, 0), frame_layer.size());
  ex.image = frame_layer(box).clone();
  ex.origin = box.tl();
  ex.painted_sum = painted_pixel_sum(ex.image);
  if (!frame_sublabels.empty()) {
    cv::Mat sub;
    frame_sublabels(box).convertTo(sub, CV_32S);
    cv::min(cv::max(sub, 0), 14, sub);
    sub.convertTo(ex.sublabels, CV_8U);
  }
  return ex;
}

void render_layers(const std::vector<LayerDraw>& layers, cv::Size size, RenderResult& out) {
  if (size.width <= 0 || size.height <= 0) throw bad("size", "output size must be positive");
  for (size_t n = 0; n < layers.size(); ++n) {
    const LayerDraw& L = layers[n];
    const std::string name = "layers[" + std::to_string(n) + "]";
    if (!L.rest || !L.triangles) throw bad(name, "has no mesh");
    check_mesh(*L.rest, *L.triangles, L.posed, name);
    if (L.exemplars.empty()) check_rgba(L.texture, name + ".texture");
    if (!L.residual.empty() && L.residual.type() != CV_32FC2) throw bad(name + ".residual", "must be H x W x 2 float32");
    if (!L.sublabels.empty() && L.sublabels.type() != CV_8UC1) throw bad(name + ".sublabels", "must be uint8");
    if (L.layer_index < 0 || L.layer_index > 31) throw bad(name, "layer_index must be in 0..31 (label palette)");
    if (L.exemplar_weights.size() != L.exemplars.size()) throw bad(name, "needs one weight per exemplar");
    const cv::Size g = L.grid.empty() ? cv::Size() : L.grid.size();
    for (size_t e = 0; e < L.exemplars.size(); ++e) {
      const ExemplarLayer* ex = L.exemplars[e];
      if (!ex) throw bad(name, "null exemplar");
      check_rgba(ex->image, name + ".exemplars[" + std::to_string(e) + "].image");
      if (!ex->sublabels.empty() && (ex->sublabels.type() != CV_8UC1 || ex->sublabels.size() != ex->image.size()))
        throw bad(name + ".exemplars[" + std::to_string(e) + "].sublabels", "must be uint8 the size of the image");
      if (L.grid.empty() || ex->map.type() != CV_32FC2 || ex->map.size() != g)
        throw bad(name + ".exemplars[" + std::to_string(e) + "].map", "must be H x W x 2 float32 over the layer's grid");
    }
  }
  // create() keeps the caller's buffers when the size matches: no fresh pages to fault in per frame.
  out.rgba.create(size, CV_32FC4);
  out.rgba.setTo(cv::Scalar::all(0));  // premultiplied while compositing
  out.labels.create(size, CV_32SC1);
  out.labels.setTo(cv::Scalar(0));

  // Every layer into its own buffer (layers in parallel; a layer alone is serial, so deterministic),
  // then composited back to front.
  std::vector<LayerImage> drawn(layers.size());
#pragma omp parallel for schedule(dynamic)
  for (int n = 0; n < int(layers.size()); ++n) draw_layer(layers[n], size, drawn[n]);
#pragma omp parallel for schedule(static)
  for (int py = 0; py < size.height; ++py) {
    cv::Vec4f* dst = out.rgba.ptr<cv::Vec4f>(py);
    int* lab = out.labels.ptr<int>(py);
    for (const LayerImage& img : drawn) {
      if (py < img.box.y || py >= img.box.br().y) continue;
      const cv::Vec4f* src = img.rgba.ptr<cv::Vec4f>(py - img.box.y);
      const int* sl = img.labels.ptr<int>(py - img.box.y);
      for (int c = 0; c < img.box.width; ++c) {
        cv::Vec4f& d = dst[img.box.x + c];
        d = src[c] + d * (1 - src[c][3]);
        if (sl[c]) lab[img.box.x + c] = sl[c];
      }
    }
    for (int c = 0; c < size.width; ++c) {  // back to straight alpha (clamped: rounding can pass 1)
      cv::Vec4f& p = dst[c];
      p = p[3] > 0 ? cv::Vec4f(std::min(p[0] / p[3], 1.0f), std::min(p[1] / p[3], 1.0f), std::min(p[2] / p[3], 1.0f),
                               std::min(p[3], 1.0f))
                   : cv::Vec4f(0, 0, 0, 0);
    }
  }
}

RenderResult render_layers(const std::vector<LayerDraw>& layers, cv::Size size) {
  RenderResult out;
  render_layers(layers, size, out);
  return out;
}

RenderResult composite_layers(const std::vector<cv::Mat>& layers, const std::vector<cv::Mat>& sublabels) {
  if (layers.empty()) throw bad("layers", "no layers to composite");
  if (!sublabels.empty() && sublabels.size() != layers.size())
    throw bad("sublabels", "needs one entry (possibly empty) per layer");
  if (layers.size() > 32) throw bad("layers", "at most 32 layers (label palette)");
  for (size_t l = 0; l < layers.size(); ++l) {
    check_rgba(layers[l], layer_name(int(l)));
    if (layers[l].size() != layers[0].size()) throw bad(layer_name(int(l)), "size differs from layers[0]");
    if (!sublabels.empty() && !sublabels[l].empty()) {
      if (sublabels[l].type() != CV_8UC1 || sublabels[l].size() != layers[0].size())
        throw bad("sublabels[" + std::to_string(l) + "]", "must be uint8 H x W, the size of the layers");
      check_sublabel_range(sublabels[l], "sublabels[" + std::to_string(l) + "]");
    }
  }
  RenderResult out;
  out.rgba = cv::Mat(layers[0].size(), CV_32FC4, cv::Scalar::all(0));
  out.labels = cv::Mat(layers[0].size(), CV_32SC1, cv::Scalar(0));
  for (size_t l = 0; l < layers.size(); ++l) {
#pragma omp parallel for schedule(static)
    for (int i = 0; i < out.rgba.rows; ++i) {
      cv::Vec4f* dst = out.rgba.ptr<cv::Vec4f>(i);
      int* lab = out.labels.ptr<int>(i);
      for (int j = 0; j < out.rgba.cols; ++j) {
        const cv::Vec4f src = premultiplied_texel(layers[l], i, j);
        dst[j] = src + dst[j] * (1 - src[3]);
        if (src[3] >= 0.5f) {
          const int sub = (sublabels.empty() || sublabels[l].empty()) ? 0 : sublabels[l].ptr<uchar>(i)[j];
          lab[j] = 1 + 16 * int(l) + sub;
        }
      }
    }
  }
  out.rgba.forEach<cv::Vec4f>([](cv::Vec4f& p, const int*) {
    p = p[3] > 0 ? cv::Vec4f(p[0] / p[3], p[1] / p[3], p[2] / p[3], p[3]) : cv::Vec4f(0, 0, 0, 0);
  });
  return out;
}

}  // namespace toonsynth
