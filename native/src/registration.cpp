#include "toonsynth/registration.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>
#include <stdexcept>

namespace toonsynth {

namespace {

[[noreturn]] void bad(const std::string& what) { throw std::invalid_argument(what); }

constexpr int kTemplatePad = 24;  // template ROI margin: the widest block reaches 16 px past a vertex
constexpr int kFramePad = 40;     // frame ROI margin: block reach + search range + blur support
constexpr double kMinSeen = 0.25;  // a push candidate is judged only when the frame shows this share of its block

double level_sigma(int level) { return level == 0 ? 0.0 : 0.5 * (1 << level); }

// Feature image of a layer: alpha, premultiplied luminance, sub-label code, all in [0, 1], and (frames
// only) how much of the pixel is hidden: not painted on this layer but covered by a layer in front,
// so the layer's absence there says nothing (0 = seen; `hidden`: CV_8U of the image's size or empty).
// With hidden pixels the first three channels are weighted by how much of the pixel is seen, so that
// blurring (and the push's bilinear reads) average the seen pixels only (normalised convolution: the
// value of a pixel near a cut line is value / seen there), not the cut layer's zeros: a cut line
// blurred like an outline would push the template's paint off it.
cv::Mat layer_features(const cv::Mat& rgba, const cv::Mat& labels, double sigma, const cv::Mat& hidden = cv::Mat()) {
  cv::Mat f(rgba.size(), CV_32FC4);
  for (int y = 0; y < rgba.rows; ++y) {
    const cv::Vec4b* src = rgba.ptr<cv::Vec4b>(y);
    const uchar* hid = hidden.empty() ? nullptr : hidden.ptr<uchar>(y);
    const int* lab = labels.empty() ? nullptr : labels.ptr<int>(y);
    cv::Vec4f* dst = f.ptr<cv::Vec4f>(y);
    for (int x = 0; x < rgba.cols; ++x) {
      const float a = src[x][3] / 255.f;
      const float lum = (0.299f * src[x][0] + 0.587f * src[x][1] + 0.114f * src[x][2]) / 255.f;
      // Distinct codes so different labels disagree; 0 = no label.
      const float code = lab && lab[x] > 0 ? 0.25f + 0.75f * static_cast<float>((lab[x] * 37) % 16) / 15.f : 0.f;
      if (hid) {
        const float h = hid[x] / 255.f, s = 1 - h;
        dst[x] = cv::Vec4f(a * s, lum * a * s, code * s, h);
      } else {
        dst[x] = cv::Vec4f(a, lum * a, code, 0.f);
      }
    }
  }
  if (sigma > 0) cv::GaussianBlur(f, f, cv::Size(0, 0), sigma, sigma, cv::BORDER_CONSTANT);
  return f;
}

cv::Vec4f at_or_zero(const cv::Mat& img, int y, int x) {
  return (x < 0 || y < 0 || x >= img.cols || y >= img.rows) ? cv::Vec4f(0, 0, 0, 0) : img.at<cv::Vec4f>(y, x);
}

// Bilinear sample at array coordinates (pixel centres at integers), zero outside.
cv::Vec4f bilinear(const cv::Mat& img, double fx, double fy) {
  const int x = static_cast<int>(std::floor(fx)), y = static_cast<int>(std::floor(fy));
  const float ax = static_cast<float>(fx - x), ay = static_cast<float>(fy - y);
  return (at_or_zero(img, y, x) * (1 - ax) + at_or_zero(img, y, x + 1) * ax) * (1 - ay) +
         (at_or_zero(img, y + 1, x) * (1 - ax) + at_or_zero(img, y + 1, x + 1) * ax) * ay;
}

// Bilinear Jacobian of a cell's map at one of its corners, per template pixel.
Eigen::Matrix2d corner_jacobian(const LatticeMesh& mesh, const Points& d, int cell, int corner) {
  const auto c = mesh.cells.row(cell);
  const Eigen::Vector2d p0 = d.row(c(0)).transpose(), p1 = d.row(c(1)).transpose(), p2 = d.row(c(2)).transpose(),
                        p3 = d.row(c(3)).transpose();
  static const double cu[4] = {0, 1, 1, 0}, cv_[4] = {0, 0, 1, 1};
  const double u = cu[corner], v = cv_[corner];
  Eigen::Matrix2d j;
  j.col(0) = ((1 - v) * (p1 - p0) + v * (p2 - p3)) / mesh.cell_size;
  j.col(1) = ((1 - u) * (p3 - p0) + u * (p2 - p1)) / mesh.cell_size;
  return j;
}

struct Similarity {
  Eigen::Matrix2d a = Eigen::Matrix2d::Identity();
  Eigen::Vector2d t = Eigen::Vector2d::Zero();
};

// Least-squares similarity (Umeyama) from template points onto joints; translation for one pair.
bool fit_similarity(const std::vector<Eigen::Vector2d>& src, const std::vector<Eigen::Vector2d>& dst, Similarity& out) {
  if (src.empty()) return false;
  if (src.size() == 1) {
    out.a.setIdentity();
    out.t = dst[0] - src[0];
    return true;
  }
  Eigen::Matrix2Xd s(2, src.size()), d(2, dst.size());
  for (size_t i = 0; i < src.size(); ++i) s.col(i) = src[i], d.col(i) = dst[i];
  const Eigen::Matrix3d m = Eigen::umeyama(s, d, true);
  out.a = m.topLeftCorner<2, 2>();
  out.t = m.topRightCorner<2, 1>();
  return true;
}

struct Block {  // one vertex's template block at one level
  int vertex;
  std::vector<cv::Vec4f> values;
  Eigen::Matrix2d tensor = Eigen::Matrix2d::Zero();  // structure tensor of the block (template space)
};

struct LevelGeometry {
  int step;                                 // search step of the level (px)
  std::vector<Eigen::Vector2d> offsets;     // template offsets of the block samples from the vertex
};

// A block is 8 x 8 samples over max(cell, 8 * step) px: about a cell at the fine level, wider and
// smoother (blurred features) at the coarse ones; a fixed sample count keeps every level cheap.
LevelGeometry level_geometry(int level, int cell_size) {
  constexpr int n = 8;
  LevelGeometry g;
  g.step = 1 << level;
  const double stride = std::max(cell_size, n * g.step) / static_cast<double>(n);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) g.offsets.emplace_back((j + 0.5 - n / 2.0) * stride, (i + 0.5 - n / 2.0) * stride);
  return g;
}

// Template blocks of the vertices whose block holds an edge (feature range above the threshold).
std::vector<Block> edge_blocks(const PreparedPuppet& pp, int layer, int level, const LevelGeometry& g,
                               const RegistrationParams& params) {
  const LatticeMesh& mesh = pp.meshes[layer];
  const cv::Mat& feat = pp.features[layer][level];
  const cv::Point o = pp.roi_origin[layer];
  std::vector<Block> blocks;
  for (int v = 0; v < mesh.rest.rows(); ++v) {
    Block b{v, {}};
    b.values.reserve(g.offsets.size());
    cv::Vec4f lo(1e9f, 1e9f, 1e9f, 0), hi(-1e9f, -1e9f, -1e9f, 0);
    const double h = std::max(1.0, 0.5 * g.step);  // gradient step: the level's blur scale
    const double cw[3] = {1.0, params.color_weight, params.label_weight};
    for (const Eigen::Vector2d& off : g.offsets) {
      const Eigen::Vector2d x = mesh.rest.row(v).transpose() + off;
      const double fx = x.x() - 0.5 - o.x, fy = x.y() - 0.5 - o.y;
      const cv::Vec4f f = bilinear(feat, fx, fy);
      b.values.push_back(f);
      for (int c = 0; c < 3; ++c) lo[c] = std::min(lo[c], f[c]), hi[c] = std::max(hi[c], f[c]);
      const cv::Vec4f gx = (bilinear(feat, fx + h, fy) - bilinear(feat, fx - h, fy)) / static_cast<float>(2 * h);
      const cv::Vec4f gy = (bilinear(feat, fx, fy + h) - bilinear(feat, fx, fy - h)) / static_cast<float>(2 * h);
      for (int c = 0; c < 3; ++c) {
        const Eigen::Vector2d gr(cw[c] * gx[c], cw[c] * gy[c]);
        b.tensor += gr * gr.transpose();
      }
    }
    const double range = std::max({static_cast<double>(hi[0] - lo[0]), params.color_weight * (hi[1] - lo[1]),
                                   params.label_weight * (hi[2] - lo[2])});
    if (range > params.edge_threshold) blocks.push_back(std::move(b));
  }
  return blocks;
}

// Four floats (one feature pixel) as a vector the compiler maps to SIMD registers.
typedef float V4 __attribute__((vector_size(16)));
inline V4 load4(const float* p) {
  V4 v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline V4 abs4(V4 v) {
  typedef int I4 __attribute__((vector_size(16)));
  I4 bits;
  std::memcpy(&bits, &v, sizeof v);
  bits &= 0x7fffffff;
  std::memcpy(&v, &bits, sizeof v);
  return v;
}

struct FrameFeatures {
  cv::Mat feat;     // CV_32FC4 over the ROI
  cv::Point origin; // ROI top-left in frame pixels
  bool empty = true;
  bool labels = false;
};

// Best shift of one block: integer candidates on the level's grid, then a direct sub-pixel search.
Eigen::Vector2d push_vertex(const Block& b, const LevelGeometry& g, int radius, const Eigen::Vector2d& pos,
                            const Eigen::Matrix2d& jac, const FrameFeatures& ff, const cv::Vec4f& w,
                            const RegistrationParams& params, double* cost_here = nullptr) {
  const int n = static_cast<int>(g.offsets.size());
  std::vector<int> ix(n), iy(n);
  std::vector<float> ax(n), ay(n);
  for (int k = 0; k < n; ++k) {
    const Eigen::Vector2d q = pos + jac * g.offsets[k];
    const double fx = q.x() - 0.5 - ff.origin.x, fy = q.y() - 0.5 - ff.origin.y;
    ix[k] = static_cast<int>(std::floor(fx));
    iy[k] = static_cast<int>(std::floor(fy));
    ax[k] = static_cast<float>(fx - ix[k]);
    ay[k] = static_cast<float>(fy - iy[k]);
  }
  const int r = radius, side = 2 * r + 1;
  // Unchecked reads when every tap of every candidate (sub-pixel ones included) lies inside the
  // feature image (the usual case: the frame ROI has a margin), bounds-checked reads otherwise.
  const int reach = r * g.step + g.step + 1;  // grid + sub-pixel (<= 3/4 step) + the bilinear tap
  const bool inside = *std::min_element(ix.begin(), ix.end()) - reach >= 0 &&
                      *std::min_element(iy.begin(), iy.end()) - reach >= 0 &&
                      *std::max_element(ix.begin(), ix.end()) + 1 + reach < ff.feat.cols &&
                      *std::max_element(iy.begin(), iy.end()) + 1 + reach < ff.feat.rows;
  const float* data = ff.feat.ptr<float>(0);
  const size_t row = ff.feat.step1();
  // SAD of the block against the frame with sample k read at integer (x, y) + fraction (fx, fy), times
  // how much of that frame pixel is seen (1 - the hidden 4th channel; the frame's other channels are
  // already weighted by it), which goes to `seen`. A
  // candidate's cost is its SAD over the seen samples only (sum / seen sum): a hidden pixel says nothing
  // of the layer, so it must neither attract a block (a fixed cost below a mismatch's) nor repel it (a
  // fixed cost above a true match's, which pushed cut layers off their cut lines). Without hidden
  // pixels every sample is seen and the cost is the plain mean SAD.
  // The unchecked read works on the 4 channels of a pixel at once (the 4th is 0 on the block's side).
  const V4 wv = {w[0], w[1], w[2], 0.f};
  auto sample_cost = [&](int k, int x, int y, float fx, float fy, double& seen) {
    cv::Vec4f f;
    if (inside) {
      const float* p0 = data + y * row + 4 * x;
      const float* p1 = p0 + row;
      const V4 f4 = (load4(p0) * (1 - fx) + load4(p0 + 4) * fx) * (1 - fy) + (load4(p1) * (1 - fx) + load4(p1 + 4) * fx) * fy;
      const float sn = 1 - f4[3];  // the frame's channels are weighted by it (layer_features)
      const V4 d = abs4(load4(b.values[k].val) * sn - f4) * wv;
      seen += sn;
      return d[0] + d[1] + d[2];
    } else {
      f = (at_or_zero(ff.feat, y, x) * (1 - fx) + at_or_zero(ff.feat, y, x + 1) * fx) * (1 - fy) +
          (at_or_zero(ff.feat, y + 1, x) * (1 - fx) + at_or_zero(ff.feat, y + 1, x + 1) * fx) * fy;
    }
    const cv::Vec4f& t = b.values[k];
    const float sn = 1 - f[3];
    seen += sn;
    return w[0] * std::abs(t[0] * sn - f[0]) + w[1] * std::abs(t[1] * sn - f[1]) + w[2] * std::abs(t[2] * sn - f[2]);
  };
  // A candidate that sees less than kMinSeen of its block is not judged (too little of it shows).
  const double min_seen = kMinSeen * n;
  // Exact early abandoning: SAD terms are >= 0 and the seen sum is at most n, so a candidate whose
  // partial sum / n already costs more than the best so far cannot win. The candidate at no shift
  // (usually near the best once a level settles) goes first; ties go to the first candidate in raster
  // order, as a full scan would pick.
  auto candidate_cost = [&](int dx, int dy, double pen, double bound) {
    double sum = 0, seen = 0;
    for (int k = 0; k < n; k += 8) {
      for (int q = k; q < k + 8 && q < n; ++q) sum += sample_cost(q, ix[q] + dx, iy[q] + dy, ax[q], ay[q], seen);
      if (sum / n + pen > bound) return std::numeric_limits<double>::infinity();
    }
    return seen < min_seen ? std::numeric_limits<double>::infinity() : sum / seen + pen;
  };
  int best = r * side + r;
  double best_cost = candidate_cost(0, 0, 0.0, std::numeric_limits<double>::infinity());
  if (cost_here) *cost_here = std::isfinite(best_cost) ? best_cost : 0.0;  // the block's matching cost where the lattice has it now
  if (!std::isfinite(best_cost)) return Eigen::Vector2d::Zero();  // the block lies (mostly) hidden: no push
  for (int b_ = -r; b_ <= r; ++b_)
    for (int a = -r; a <= r; ++a) {
      const int idx = (b_ + r) * side + (a + r);
      if (idx == r * side + r) continue;
      const int dx = a * g.step, dy = b_ * g.step;
      const double c = candidate_cost(dx, dy, params.displacement_penalty * std::hypot(dx, dy), best_cost);
      if (c < best_cost || (c == best_cost && idx < best)) best_cost = c, best = idx;
    }
  Eigen::Vector2d t((best % side - r) * g.step, (best / side - r) * g.step);
  // Sub-pixel: halve the step twice, trying the four axis neighbours of the best shift so far. The
  // cost is evaluated directly (not fitted: SAD is V-shaped and asymmetric, a fit would drift); a
  // trial that cannot beat the best so far is abandoned as above.
  auto cost_at = [&](const Eigen::Vector2d& s, double bound) {
    const double pen = params.displacement_penalty * s.norm();
    double sum = 0, seen = 0;
    for (int k = 0; k < n; k += 8) {
      for (int q = k; q < k + 8 && q < n; ++q) {
        const double fx = ix[q] + ax[q] + s.x(), fy = iy[q] + ay[q] + s.y();
        const int x = static_cast<int>(std::floor(fx)), y = static_cast<int>(std::floor(fy));
        sum += sample_cost(q, x, y, static_cast<float>(fx - x), static_cast<float>(fy - y), seen);
      }
      if (sum / n + pen >= bound) return std::numeric_limits<double>::infinity();
    }
    return seen < min_seen ? std::numeric_limits<double>::infinity() : sum / seen + pen;
  };
  for (double h = 0.5 * g.step; h >= 0.25 * g.step; h /= 2) {
    const Eigen::Vector2d centre = t;
    for (const Eigen::Vector2d& dir : {Eigen::Vector2d(h, 0), Eigen::Vector2d(-h, 0), Eigen::Vector2d(0, h), Eigen::Vector2d(0, -h)}) {
      const double c = cost_at(centre + dir, best_cost);
      if (c < best_cost) best_cost = c, t = centre + dir;
    }
  }
  return t;
}

// The push weighted by how well the block sees each direction (RegistrationParams::aperture_damping):
// the template structure tensor T carried into the frame by the vertex's Jacobian J (a gradient g
// becomes J^-T g), then t along each eigenvector scaled by lambda / (lambda + damping lambda_max).
Eigen::Vector2d confident_push(const Eigen::Vector2d& t, const Eigen::Matrix2d& tensor, const Eigen::Matrix2d& jac,
                               double damping) {
  if (damping <= 0 || t.isZero()) return t;
  const double det = jac.determinant();
  if (!(std::abs(det) > 1e-12)) return t;
  const Eigen::Matrix2d jinv = jac.inverse();
  const Eigen::Matrix2d tf = jinv.transpose() * tensor * jinv;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(tf);
  const Eigen::Vector2d lam = es.eigenvalues().cwiseMax(0.0);
  const double top = lam.maxCoeff();
  if (!(top > 0)) return Eigen::Vector2d::Zero();
  const Eigen::Matrix2d v = es.eigenvectors();
  const Eigen::Vector2d along = v.transpose() * t;
  const Eigen::Vector2d c(lam[0] / (lam[0] + damping * top), lam[1] / (lam[1] + damping * top));
  return v * along.cwiseProduct(c);
}

void apply_pins(std::vector<Points>& d, const std::vector<Pin>& pins) {
  for (const Pin& p : pins) d[p.layer].row(p.vertex) = p.position.transpose();
}

// One shape-matching pass: every cell's reference square (shape x rest) rotated onto its current corners; every vertex
// to the pixel-count-weighted mean of its cells' goals. Serial: it is cheap next to the push, and
// a parallel region per pass per layer costs more in barriers than it saves on a busy machine.
void regularize(const LatticeMesh& mesh, const std::vector<std::pair<int, int>>* vertex_cells, const Eigen::Matrix2d& shape,
                Points& d, const std::vector<char>* only = nullptr) {
  const int nc = static_cast<int>(mesh.cells.rows());
  std::vector<Eigen::Vector2d> goal(4 * nc);
  for (int c = 0; c < nc; ++c) {
    Eigen::Vector2d p[4], q[4], pc = Eigen::Vector2d::Zero(), qc = Eigen::Vector2d::Zero();
    for (int k = 0; k < 4; ++k) {
      p[k] = d.row(mesh.cells(c, k)).transpose();
      q[k] = shape * mesh.rest.row(mesh.cells(c, k)).transpose();  // the layer's reference shape
      pc += p[k] / 4;
      qc += q[k] / 4;
    }
    double dot = 0, cross = 0;
    for (int k = 0; k < 4; ++k) {
      const Eigen::Vector2d a = q[k] - qc, b = p[k] - pc;
      dot += a.dot(b);
      cross += a.x() * b.y() - a.y() * b.x();
    }
    const double th = std::atan2(cross, dot), cs = std::cos(th), sn = std::sin(th);
    for (int k = 0; k < 4; ++k) {
      const Eigen::Vector2d a = q[k] - qc;
      goal[4 * c + k] = pc + Eigen::Vector2d(cs * a.x() - sn * a.y(), sn * a.x() + cs * a.y());
    }
  }
  const int nv = static_cast<int>(d.rows());
  for (int v = 0; v < nv; ++v) {
    if (only && !(*only)[v]) continue;
    Eigen::Vector2d sum = Eigen::Vector2d::Zero();
    double wsum = 0;
    for (const auto& [cell, corner] : vertex_cells[v]) {
      const double w = mesh.cell_pixel_count[cell];
      sum += w * goal[4 * cell + corner];
      wsum += w;
    }
    if (wsum > 0) d.row(v) = (sum / wsum).transpose();
  }
}

// Cells with a flipped (or degenerate) triangle: signed area <= 0 in y-down coordinates.
std::vector<int> flipped_cells(const LatticeMesh& mesh, const Points& d) {
  std::vector<int> out;
  auto area = [&](int a, int b, int c) {
    const Eigen::Vector2d p = d.row(a).transpose(), q = d.row(b).transpose(), r = d.row(c).transpose();
    return (q - p).x() * (r - p).y() - (q - p).y() * (r - p).x();
  };
  for (int c = 0; c < mesh.cells.rows(); ++c) {
    const auto k = mesh.cells.row(c);
    if (area(k(0), k(1), k(2)) <= 0 || area(k(0), k(2), k(3)) <= 0) out.push_back(c);
  }
  return out;
}

// Untangles a layer: where cells are flipped, extra shape-matching passes over those cells and the
// cells around them (their vertices' other cells), the rest of the lattice held, until no cell is
// flipped or `passes` run out. A lattice without flips is left exactly as it is.
void untangle(const LatticeMesh& mesh, const std::vector<std::pair<int, int>>* vertex_cells, const Eigen::Matrix2d& shape,
              Points& d, int passes, const std::vector<int>& pinned) {
  const int nv = static_cast<int>(d.rows());
  for (int pass = 0; pass < passes; ++pass) {
    const std::vector<int> bad_cells = flipped_cells(mesh, d);
    if (bad_cells.empty()) return;
    // The flipped cells' vertices, grown by one ring of cells, and by one more every 8 passes.
    std::vector<char> only(nv, 0);
    for (int c : bad_cells)
      for (int k = 0; k < 4; ++k) only[mesh.cells(c, k)] = 1;
    for (int grow = 0; grow <= pass / 8; ++grow) {
      std::vector<char> next = only;
      for (int v = 0; v < nv; ++v)
        if (only[v])
          for (const auto& [cell, corner] : vertex_cells[v])
            for (int k = 0; k < 4; ++k) next[mesh.cells(cell, k)] = 1;
      only.swap(next);
    }
    for (int v : pinned) only[v] = 0;
    regularize(mesh, vertex_cells, shape, d, &only);
  }
}

// Moves a located point of a mesh by delta: the least-norm change of its cell's corners.
void move_point(const LatticeMesh& mesh, Points& d, const CellPoint& at, const Eigen::Vector2d& delta) {
  const double u = at.u, v = at.v;
  const double w[4] = {(1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v};
  const double n2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2] + w[3] * w[3];
  for (int k = 0; k < 4; ++k) d.row(mesh.cells(at.cell, k)) += (w[k] / n2 * delta).transpose();
}

struct Affine {  // x -> a x + t, the project's pixel convention (centres at +0.5)
  Eigen::Matrix2d a = Eigen::Matrix2d::Identity();
  Eigen::Vector2d t = Eigen::Vector2d::Zero();
};

// Least-squares affine map of the rest vertices onto v (exact when v is an affine image of them).
Affine fit_affine(const Points& rest, const Points& v) {
  Eigen::MatrixXd x(rest.rows(), 3);
  x << rest, Eigen::VectorXd::Ones(rest.rows());
  const Eigen::MatrixXd m = x.colPivHouseholderQr().solve(Eigen::MatrixXd(v));  // 3 x 2
  Affine f;
  f.a = m.topRows<2>().transpose();
  f.t = m.row(2).transpose();
  return f;
}

// Zero-mean normalised correlation of two float images of one size (ECC's criterion).
double correlation(const cv::Mat& a, const cv::Mat& b, const cv::Mat& mask = cv::Mat()) {  // mask: CV_8U, where to compare
  cv::Scalar ma, sa, mb, sb;
  cv::meanStdDev(a, ma, sa, mask);
  cv::meanStdDev(b, mb, sb, mask);
  if (sa[0] <= 0 || sb[0] <= 0) return -1;
  cv::Mat za = a - ma[0], zb = b - mb[0];
  if (!mask.empty()) za.setTo(0, mask == 0), zb.setTo(0, mask == 0);
  return za.dot(zb) / (std::sqrt(za.dot(za)) * std::sqrt(zb.dot(zb)));
}

// A layer's alpha over its box (+ margin), blurred and downscaled by f, for ECC. Index i of the image
// sits at position (i + 0.5) f + origin in the project's pixel convention.
struct AlphaView {
  cv::Mat img;
  cv::Mat seen;  // frames with hidden pixels: CV_8U, nonzero where the view may be compared (else empty)
  Eigen::Vector2d origin;
  double f = 1;  // template px per view px
};

cv::Mat blurred_view(const cv::Mat& img, int f) {  // img: CV_32F, blurred by f px and downscaled by f
  cv::Mat v;
  cv::GaussianBlur(img, v, cv::Size(0, 0), 1.0 * f, 1.0 * f, cv::BORDER_CONSTANT);
  if (f > 1) cv::resize(v, v, cv::Size((v.cols + f - 1) / f, (v.rows + f - 1) / f), 0, 0, cv::INTER_AREA);
  return v;
}

AlphaView alpha_view(const cv::Mat& alpha, cv::Rect box, int f) {  // alpha: the box's pixels
  AlphaView v;
  alpha.convertTo(v.img, CV_32F, 1.0 / 255.0);
  v.img = blurred_view(v.img, f);
  v.origin = Eigen::Vector2d(box.x, box.y);
  v.f = f;
  return v;
}

// The same view seen `scale` times larger (f / scale px per view pixel): a rigid ECC between it and a
// frame view of f px per pixel is a similarity of that scale between the layers.
AlphaView alpha_view(const cv::Mat& alpha, cv::Rect box, int f, double scale) {
  if (scale == 1) return alpha_view(alpha, box, f);
  AlphaView v;
  cv::Mat a;
  alpha.convertTo(a, CV_32F, 1.0 / 255.0);
  cv::GaussianBlur(a, a, cv::Size(0, 0), 1.0 * f, 1.0 * f, cv::BORDER_CONSTANT);
  v.f = f / scale;
  // View index i samples box pixel (i + 0.5) f' - 0.5 (pixel centres at integers), f' = v.f.
  const cv::Matx23d m(v.f, 0, 0.5 * (v.f - 1), 0, v.f, 0.5 * (v.f - 1));
  cv::warpAffine(a, v.img, m, cv::Size(static_cast<int>(std::ceil(a.cols / v.f)), static_cast<int>(std::ceil(a.rows / v.f))),
                 cv::INTER_LINEAR | cv::WARP_INVERSE_MAP, cv::BORDER_CONSTANT, 0);
  v.origin = Eigen::Vector2d(box.x, box.y);
  return v;
}

// The view of a frame layer cut where layers in front cover it (hidden: CV_8U over the box): alpha
// averaged over the seen pixels only (normalised convolution: the cut layer's zeros under the front,
// blurred, would read as an outline at the cut line), compared where at least half of a view pixel's
// neighbourhood is seen (the seen average extends into the hidden pixels by the blur's reach).
AlphaView seen_alpha_view(const cv::Mat& alpha, const cv::Mat& hidden, cv::Rect box, int f) {
  AlphaView v;
  cv::Mat seen, a;
  hidden.convertTo(seen, CV_32F, -1.0 / 255.0, 1.0);
  alpha.convertTo(a, CV_32F, 1.0 / 255.0);
  const cv::Mat sv = blurred_view(seen, f), av = blurred_view(a.mul(seen), f);
  v.seen = sv >= 0.5f;
  // Not cleared where unseen: ECC reads gradients at the seen pixels next to the hidden ones, and a
  // step to zero there would be an edge the layer does not have.
  v.img = av / cv::max(sv, 1e-3f);
  v.origin = Eigen::Vector2d(box.x, box.y);
  v.f = f;
  return v;
}

// ECC's warp (frame-image index -> template-image index) for P: template -> frame, and back.
cv::Mat to_warp(const Affine& p, const AlphaView& t, const AlphaView& fr) {
  const Eigen::Matrix2d b = p.a.inverse();
  const Eigen::Vector2d c = -b * p.t;
  const Eigen::Matrix2d in_f = b * fr.f / t.f;
  const Eigen::Vector2d w = (b * (Eigen::Vector2d::Constant(0.5 * fr.f) + fr.origin) + c - t.origin) / t.f -
                            Eigen::Vector2d::Constant(0.5);
  cv::Mat m(2, 3, CV_32F);
  for (int r = 0; r < 2; ++r)
    m.at<float>(r, 0) = float(in_f(r, 0)), m.at<float>(r, 1) = float(in_f(r, 1)), m.at<float>(r, 2) = float(w[r]);
  return m;
}

Affine from_warp(const cv::Mat& m, const AlphaView& t, const AlphaView& fr) {
  Eigen::Matrix2d in_f;
  in_f << m.at<float>(0, 0), m.at<float>(0, 1), m.at<float>(1, 0), m.at<float>(1, 1);
  const Eigen::Matrix2d b = in_f * t.f / fr.f;
  const Eigen::Vector2d w(m.at<float>(0, 2), m.at<float>(1, 2));
  const Eigen::Vector2d c = t.f * (w + Eigen::Vector2d::Constant(0.5)) + t.origin -
                            b * (Eigen::Vector2d::Constant(0.5 * fr.f) + fr.origin);
  Affine p;
  p.a = b.inverse();
  p.t = -p.a * c;
  return p;
}

// The correlation of the frame view with the template view moved by p.
double view_correlation(const Affine& p, const AlphaView& t, const AlphaView& fr) {
  cv::Mat warped;
  cv::warpAffine(t.img, warped, to_warp(p, t, fr), fr.img.size(), cv::INTER_LINEAR | cv::WARP_INVERSE_MAP,
                 cv::BORDER_CONSTANT, 0);
  return correlation(fr.img, warped, fr.seen);
}

// ECC (affine motion) from p; false when it fails or gives a non-finite warp.
bool ecc(const AlphaView& t, const AlphaView& fr, Affine& p, double& rho, int iterations, int motion = cv::MOTION_AFFINE) {
  cv::Mat w = to_warp(p, t, fr);
  const cv::TermCriteria stop(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, iterations, 1e-5);
  try {
    if (fr.seen.empty()) {
      rho = cv::findTransformECC(fr.img, t.img, w, cv::MOTION_AFFINE, stop, cv::noArray(), 1);
    } else {
      // ECC masks its moving image only: with hidden frame pixels the frame moves (inverse warp) and
      // its seen pixels are the mask, so the template is compared where the frame shows the layer.
      cv::Mat inv;
      cv::invertAffineTransform(w, inv);
      rho = cv::findTransformECC(t.img, fr.img, inv, motion, stop, fr.seen, 1);
      cv::invertAffineTransform(inv, w);
    }
  } catch (const cv::Exception&) {
    return false;
  }
  if (!cv::checkRange(w)) return false;
  p = from_warp(w, t, fr);
  return std::isfinite(rho);
}

struct Shape {  // area, centroid and principal axis of an alpha mask (project's pixel convention)
  double area = 0, angle = 0, elongation = 1;
  Eigen::Vector2d centroid = Eigen::Vector2d::Zero();
};

Shape shape_of(const cv::Mat& alpha, cv::Rect box) {  // alpha: the box's pixels
  const cv::Moments m = cv::moments(alpha, false);
  Shape s;
  s.area = m.m00;
  if (m.m00 <= 0) return s;
  s.centroid = Eigen::Vector2d(m.m10 / m.m00 + box.x + 0.5, m.m01 / m.m00 + box.y + 0.5);
  s.angle = 0.5 * std::atan2(2 * m.mu11, m.mu20 - m.mu02);
  const double tr = m.mu20 + m.mu02, det = m.mu20 * m.mu02 - m.mu11 * m.mu11;
  const double disc = std::sqrt(std::max(0.0, tr * tr / 4 - det));
  const double l1 = tr / 2 + disc, l2 = std::max(1e-12, tr / 2 - disc);
  s.elongation = std::sqrt(l1 / l2);
  return s;
}

double wrap_angle(double a) { return std::remainder(a, 2 * 3.14159265358979323846); }  // [-pi, pi]

// Luminance times alpha of an RGBA image (the registration's feature), 0..255 as alpha_view reads an alpha:
// its paint's texture and its outline in one image.
cv::Mat premultiplied_luminance(const cv::Mat& rgba) {
  cv::Mat lum;
  cv::extractChannel(layer_features(rgba, cv::Mat(), 0), lum, 1);
  return lum * 255.0;
}

// A layer whose paint varies inside (see PreparedPuppet::textured), not painted flat.
bool textured_paint(const cv::Mat& rgba) {
  cv::Mat alpha, core, lum;
  cv::extractChannel(rgba, alpha, 3);
  cv::erode(alpha >= 128, core, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(9, 9)));
  if (cv::countNonZero(core) < 64) return false;
  cv::transform(rgba, lum, cv::Matx14f(0.299f, 0.587f, 0.114f, 0.f));
  cv::Scalar mean, sd;
  cv::meanStdDev(lum, mean, sd, core);
  return sd[0] >= 2.5;
}

// A cut layer's length from its paint: where its ends lie under the front its alpha cannot say how long
// it is, its texture can. An affine ECC on luminance times alpha (texture and outline in one image) from
// the alpha's fit, compared on the frame's seen pixels; of what it finds only the stretch along the
// template's long axis is kept, and how far along that axis it moves the seen paint (a seen part's bend,
// or a thin sliver of it, reads as a shear the hidden part need not share). trt, frf: the template's and the
// frame's RGBA over their boxes rt, rf; hid: the frame's hidden pixels over rf; st, sf: their alpha's
// shapes. best is kept when the texture agrees hardly better or the stretch is beyond 20 %.
void stretch_from_texture(const cv::Mat& trt, const cv::Mat& frf, cv::Rect rt, cv::Rect rf, const cv::Mat& hid, const Shape& st,
                          const Shape& sf, int mid, int fine, double view_scale, Affine& best) {
  const cv::Mat tl = premultiplied_luminance(trt), fl = premultiplied_luminance(frf);
  const AlphaView tv = alpha_view(tl, rt, fine, view_scale), fv = seen_alpha_view(fl, hid, rf, fine);
  Affine p = best;
  double rho;
  if (mid > fine && !ecc(alpha_view(tl, rt, mid, view_scale), seen_alpha_view(fl, hid, rf, mid), p, rho, 30, cv::MOTION_AFFINE))
    return;
  if (!ecc(tv, fv, p, rho, 10, cv::MOTION_AFFINE) || p.a.determinant() <= 0) return;
  // Less than a thousandth of correlation gained: the alpha's fit places the paint already.
  if (!(view_correlation(p, tv, fv) >= view_correlation(best, tv, fv) + 1e-3)) return;
  const Eigen::Vector2d axis(std::cos(st.angle), std::sin(st.angle));
  const double k = axis.dot(best.a.inverse() * p.a * axis);  // the stretch along it, in template space
  if (!(k > 1 / 1.2 && k < 1.2)) return;
  // The alpha's fit says where the seen part lies across the axis and how it is turned; the texture adds
  // how far along it lies, at the template point the alpha puts under the seen centroid.
  const Eigen::Vector2d seen = best.a.inverse() * (sf.centroid - best.t);
  const Eigen::Vector2d along = (best.a * axis).normalized();
  Affine q;
  q.a = best.a * (Eigen::Matrix2d::Identity() + (k - 1) * axis * axis.transpose());
  q.t = sf.centroid + along * along.dot(p.a * seen + p.t - sf.centroid) - q.a * seen;
  best = q;
}

// A cut limb's length from the outline the frame shows: the rigid fit `best` (template -> frame, at the
// view scale) stretched k times along the template's long axis about the template point under the seen
// centroid, k in 1 +- 20 % by 2 % steps, each refitted rigidly and compared on the frame's seen pixels of
// the view fm; the peak, refined between the steps, is refitted on the finer view ff and kept if it
// agrees better there than best (best_rho: its seen correlation on ff). A seen sliver of an end that
// lies mostly under the front says where that end is; an end hidden whole lets the correlation climb
// with the stretch (hidden pixels never disagree) to a plateau, and best is kept. ta: the template's
// alpha over rt.
void stretch_from_outline(const cv::Mat& ta, cv::Rect rt, const AlphaView& fm, const AlphaView& ff, const Shape& st,
                          const Shape& sf, double view_scale, double best_rho, Affine& best) {
  const Eigen::Vector2d axis(std::cos(st.angle), std::sin(st.angle));
  const Eigen::Vector2d c = best.a.inverse() * (sf.centroid - best.t);
  // The template drawn k times longer along the axis about c, over the box that holds it; its rigid fit,
  // composed with the stretch, is an affine map of the template. Returns the seen correlation.
  const Affine rigid = best;
  auto fit_at = [&](double k, const AlphaView& fr, Affine& fit) {
    Affine s;
    s.a = Eigen::Matrix2d::Identity() + (k - 1) * axis * axis.transpose();
    s.t = c - s.a * c;
    Eigen::Vector2d lo = Eigen::Vector2d::Constant(std::numeric_limits<double>::infinity()), hi = -lo;
    for (int corner = 0; corner < 4; ++corner) {
      const Eigen::Vector2d q = s.a * Eigen::Vector2d(rt.x + (corner & 1) * rt.width, rt.y + (corner >> 1) * rt.height) + s.t;
      lo = lo.cwiseMin(q), hi = hi.cwiseMax(q);
    }
    const cv::Rect rk(cv::Point(static_cast<int>(std::floor(lo.x())), static_cast<int>(std::floor(lo.y()))),
                      cv::Point(static_cast<int>(std::ceil(hi.x())), static_cast<int>(std::ceil(hi.y()))));
    // Pixel (i, j) of rk, centre (rk.x + i + 0.5, rk.y + j + 0.5), samples the template at s^-1 of it.
    const Eigen::Matrix2d b = s.a.inverse();
    const Eigen::Vector2d o = b * (Eigen::Vector2d(rk.x + 0.5, rk.y + 0.5) - s.t) - Eigen::Vector2d(rt.x + 0.5, rt.y + 0.5);
    cv::Mat stretched;
    cv::warpAffine(ta, stretched, cv::Matx23d(b(0, 0), b(0, 1), o.x(), b(1, 0), b(1, 1), o.y()), rk.size(),
                   cv::INTER_LINEAR | cv::WARP_INVERSE_MAP, cv::BORDER_CONSTANT, 0);
    const AlphaView tv = alpha_view(stretched, rk, static_cast<int>(fr.f), view_scale);
    if (tv.img.rows < 8 || tv.img.cols < 8) return -2.0;
    Affine r = rigid;  // s keeps c in place: the rigid fit is the start
    double rho;
    if (!ecc(tv, fr, r, rho, 10, cv::MOTION_EUCLIDEAN)) return -2.0;
    fit.a = r.a * s.a;
    fit.t = r.a * s.t + r.t;
    return view_correlation(r, tv, fr);
  };
  constexpr double kStep = 0.02;
  constexpr int kSteps = 10;
  std::vector<double> rho(2 * kSteps + 1);
  Affine grid_fit;  // only the peak's fit is kept, refitted below
  for (int i = 0; i <= 2 * kSteps; ++i) rho[i] = fit_at(1 + (i - kSteps) * kStep, fm, grid_fit);
  const int top = static_cast<int>(std::max_element(rho.begin(), rho.end()) - rho.begin());
  // A clear peak: a tenth or more of the rigid fit's misfit removed, and the range's two ends below the
  // peak by half its own misfit (an end hidden whole: the correlation climbs to a plateau instead).
  const double misfit = 1 - rho[top];
  if (top == kSteps || !(misfit <= 0.9 * (1 - rho[kSteps])) || !(rho[0] <= rho[top] - 0.5 * misfit) ||
      !(rho[2 * kSteps] <= rho[top] - 0.5 * misfit))
    return;
  // The peak between the grid's steps (a parabola through the best and its neighbours), fitted at the
  // fine view; kept if it agrees better there than the rigid fit.
  const double l = rho[top - 1], m = rho[top], r = rho[top + 1], curv = l - 2 * m + r;
  const double k = 1 + (top - kSteps + (curv < 0 && l >= -1 && r >= -1 ? 0.5 * (l - r) / curv : 0.0)) * kStep;
  Affine fit;
  if (fit_at(k, ff, fit) > best_rho) best = fit;
}

// The template layer's alpha moved onto the frame layer's: ECC (affine motion) from the skeleton's
// start and from starts that put the two shapes' centroids (and principal axes) together -- the
// skeleton S_o can be far from the painted pose when the artist exaggerates -- compared coarse, the
// best refined; with outline_stretch a cut layer then takes its length from the outline it shows
// (stretch_from_outline), and with texture_stretch (a layer painted with texture) from that texture
// (stretch_from_texture). Returns false (keep the start) when nothing beats the start's
// correlation or the fitted map flips the layer (a stretch beyond [1/max_stretch, max_stretch] x the
// start's scale is clamped).
bool affine_alignment(const cv::Mat& template_rgba, const cv::Mat& frame_rgba, const cv::Mat& hidden, const Affine& skeleton,
                      double figure_scale, double max_stretch, bool outline_stretch, bool texture_stretch, Affine& out) {
  constexpr int kPad = 12;
  // The alpha channel over the painted box + margin only (no full-canvas copies: fresh pages are slow).
  auto alpha_box = [](const cv::Mat& rgba, cv::Mat& alpha) {
    int x0 = rgba.cols, x1 = -1, y0 = rgba.rows, y1 = -1;
    for (int y = 0; y < rgba.rows; ++y) {
      const cv::Vec4b* p = rgba.ptr<cv::Vec4b>(y);
      for (int x = 0; x < rgba.cols; ++x)
        if (p[x][3]) x0 = std::min(x0, x), x1 = std::max(x1, x), y0 = std::min(y0, y), y1 = std::max(y1, y);
    }
    if (x1 < 0) return cv::Rect();
    const cv::Rect box = cv::Rect(cv::Point(x0 - kPad, y0 - kPad), cv::Point(x1 + 1 + kPad, y1 + 1 + kPad)) &
                         cv::Rect(cv::Point(0, 0), rgba.size());
    cv::extractChannel(rgba(box), alpha, 3);
    return box;
  };
  cv::Mat ta, fa;  // alpha over rt / rf
  const cv::Rect rt = alpha_box(template_rgba, ta), rf = alpha_box(frame_rgba, fa);

  if (rt.area() == 0 || rf.area() == 0) return false;
  const int side = std::max({rt.width, rt.height, rf.width, rf.height});
  const int coarse = std::max(1, side / 64), fine = std::max(1, side / 192);
  // Frame pixels seen: not hidden behind a layer in front (a view pixel counts when mostly seen).
  cv::Mat hid;
  if (!hidden.empty()) {
    const cv::Rect grown = cv::Rect(rf.x - 3 * kPad, rf.y - 3 * kPad, rf.width + 6 * kPad, rf.height + 6 * kPad) &
                           cv::Rect(cv::Point(0, 0), hidden.size());
    if (cv::countNonZero(hidden(grown)) > 0) hid = hidden(rf);
  }
  auto frame_view = [&](int f) { return hid.empty() ? alpha_view(fa, rf, f) : seen_alpha_view(fa, hid, rf, f); };
  const Shape st = shape_of(ta, rt), sf = shape_of(fa, rf);
  // A cut layer's alpha may not say how long the layer is (its end may lie under the front): it is
  // fitted as a similarity at a few scales (its template views drawn at that scale, fitted rigidly),
  // the whole figure's first, not at its own joints' alone (two noisy joints on a short bone made an
  // upper arm 0.7 x its length, and the stretch bound then kept it short).
  const AlphaView fc = frame_view(coarse), ff = frame_view(fine);
  if (ff.img.rows < 8 || ff.img.cols < 8) return false;
  // The scales a cut layer is tried at (rigid fits, below): the figure's first, then its own joints'
  // (within 20 % of the figure's) and the figure's +-10 % (a part painted longer or shorter as a whole);
  // the best seen correlation wins, ties going to the figure's. Its length along its axis is then
  // refined by what its outline shows (stretch_from_outline).
  std::vector<double> scales = {hid.empty() ? 1.0 : figure_scale};
  if (!hid.empty()) {
    const double own = std::sqrt(std::abs(skeleton.a.determinant()));
    scales.insert(scales.end(), {std::clamp(own, figure_scale / 1.2, figure_scale * 1.2), figure_scale * 1.1, figure_scale / 1.1});
  }

  // Starts: the skeleton's; the same moved so the centroids meet; and turned so the principal axes
  // agree too (the turn nearest the skeleton's, as an axis has two directions).
  Affine start = skeleton;  // a cut layer's: the skeleton's turn and placement at the figure's scale
  if (!hid.empty()) {
    const Eigen::Vector2d lands = skeleton.a * st.centroid + skeleton.t;
    start.a = skeleton.a * (figure_scale / std::sqrt(std::abs(skeleton.a.determinant())));
    start.t = lands - start.a * st.centroid;
  }
  // Rigid, not affine, for a cut layer: where its ends lie under the front, an affine fit stretches and
  // shears them into the hidden pixels at no cost (a torso 15 % longer, an upper arm turned 25 degrees
  // off); the shape matching and P_r then bend it. A cut part the artist painted longer stays at the
  // figure's scale here (a thigh 15 % longer, its end under the shin).
  const int motion = hid.empty() ? cv::MOTION_AFFINE : cv::MOTION_EUCLIDEAN;
  std::vector<Affine> starts = {start};
  const double area_ratio = sf.area / std::max(1e-9, st.area * std::abs(start.a.determinant()));
  if (area_ratio > 0.6 && area_ratio < 1.6) {  // a layer painted whole: its centroid is comparable
    Affine moved = start;
    moved.t = sf.centroid - start.a * st.centroid;
    starts.push_back(moved);
    if (st.elongation > 1.3 && sf.elongation > 1.3) {
      const double start_turn = std::atan2(start.a(1, 0) - start.a(0, 1), start.a(0, 0) + start.a(1, 1));
      double turn = wrap_angle(sf.angle - st.angle);
      if (std::abs(wrap_angle(turn + 3.14159265358979323846 - start_turn)) < std::abs(wrap_angle(turn - start_turn)))
        turn = wrap_angle(turn + 3.14159265358979323846);
      const double scale = std::sqrt(std::abs(start.a.determinant()));
      Affine turned;
      turned.a = scale * Eigen::Rotation2Dd(turn).toRotationMatrix();
      turned.t = sf.centroid - turned.a * st.centroid;
      starts.push_back(turned);
    }
  }
  // The best coarse fit that turns the layer less than 90 degrees from the skeleton's start: alpha alone
  // cannot tell a symmetric shape from its half-turn, the skeleton can.
  auto turn_of = [](const Eigen::Matrix2d& a) { return std::atan2(a(1, 0) - a(0, 1), a(0, 0) + a(1, 1)); };
  const double start_turn = turn_of(start.a);
  Affine best = start;
  double best_rho = -2, view_scale = scales[0];
  for (double sc : scales) {
    const AlphaView tc = alpha_view(ta, rt, coarse, sc);
    for (Affine p : starts) {
      if (!hid.empty()) {  // the start at this scale, the template centroid where it lands
        const Eigen::Vector2d lands = p.a * st.centroid + p.t;
        p.a *= sc / std::sqrt(std::abs(p.a.determinant()));
        p.t = lands - p.a * st.centroid;
      }
      double rho;
      if (!ecc(tc, fc, p, rho, 30, motion)) continue;
      // ECC's masked correlation is over the template pixels that land on seen frame pixels, a support
      // that differs from fit to fit: a cut layer's fits are compared on the frame's seen pixels instead.
      if (!hid.empty()) rho = view_correlation(p, tc, fc);
      if (rho > best_rho && std::abs(wrap_angle(turn_of(p.a) - start_turn)) < 1.5707963267948966)
        best_rho = rho, best = p, view_scale = sc;
    }
  }
  if (best_rho <= -2) return false;
  const AlphaView tf = alpha_view(ta, rt, fine, view_scale);
  if (tf.img.rows < 8 || tf.img.cols < 8) return false;
  double rho;
  // Refined in two steps (half the fine resolution first): the full-resolution pass then starts close.
  const int mid = std::max(1, side / 96);
  const AlphaView fm = mid > fine ? frame_view(mid) : ff;
  if (mid > fine) {
    const AlphaView tm = alpha_view(ta, rt, mid, view_scale);
    Affine p = best;
    if (ecc(tm, fm, p, rho, 30, motion)) best = p;
  }
  if (!ecc(tf, ff, best, rho, 10, motion)) return false;
  if (!hid.empty()) rho = view_correlation(best, tf, ff);  // as the starts were compared
  if (!(rho > view_correlation(skeleton, tf, ff) + 1e-4)) return false;
  // A cut limb mostly seen: its length from the outline it shows (of a stub, the stretch is a guess).
  if (outline_stretch && !hid.empty() && st.elongation > 1.3 && sf.area >= 0.5 * st.area * view_scale * view_scale)
    stretch_from_outline(ta, rt, fm, ff, st, sf, view_scale, rho, best);
  if (texture_stretch && !hid.empty())
    stretch_from_texture(template_rgba(rt), frame_rgba(rf), rt, rf, hid, st, sf, mid, fine, view_scale, best);
  if (best.a.determinant() <= 0) return false;
  // A stretch beyond the bound (a bent limb fitted by one affine map) is clamped to it, keeping where
  // the template centroid lands: the start is still right, the shape matching less lenient.
  const Eigen::JacobiSVD<Eigen::Matrix2d> svd(best.a, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const double scale = std::sqrt(std::abs(start.a.determinant()));
  const Eigen::Vector2d sv = svd.singularValues().cwiseMax(scale / max_stretch).cwiseMin(scale * max_stretch);
  const Eigen::Vector2d lands = best.a * st.centroid + best.t;
  out.a = svd.matrixU() * sv.asDiagonal() * svd.matrixV().transpose();
  out.t = lands - out.a * st.centroid;
  return true;
}

// Per layer: min(alpha of the layers in front of it, 255 - its own alpha), CV_8U over the frame, for a
// layer the frame shows cut where those cover it, kept only over the covered regions its outline meets;
// an empty Mat for a layer painted whole (or uncovered). Layers of equal depth do not hide each other.
std::vector<cv::Mat> hidden_masks(const PreparedPuppet& pp, const std::vector<cv::Mat>& frame_layers) {
  const int nl = static_cast<int>(frame_layers.size());
  std::vector<int> order(nl);
  for (int l = 0; l < nl; ++l) order[l] = l;
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return pp.puppet.layers[a].depth < pp.puppet.layers[b].depth; });
  std::vector<cv::Mat> out(nl);
  cv::Mat front = cv::Mat::zeros(frame_layers[0].size(), CV_8U), pending = front.clone(), alpha;
  const cv::Mat cross = cv::getStructuringElement(cv::MORPH_CROSS, cv::Size(3, 3));
  for (int k = 0; k < nl; ++k) {
    const int l = order[k];
    if (k > 0 && pp.puppet.layers[order[k - 1]].depth != pp.puppet.layers[l].depth) front = cv::max(front, pending);
    cv::extractChannel(frame_layers[l], alpha, 3);
    pending = cv::max(pending, alpha);
    if (cv::countNonZero(front) == 0) continue;
    // Cut = painted up to what covers it: the covered pixels just outside its outline (contact) and
    // none of its paint under them. A layer painted on underneath (the usual cut-out part) has paint
    // under the front wherever they overlap -- an area, against contact's line -- and is left alone.
    // Both counts are in pixels of the same outline, so the rule holds at any canvas size.
    const cv::Mat painted = alpha >= 128, covered = front >= 128;
    cv::Mat ring;
    cv::dilate(painted, ring, cross);
    ring &= ~painted;
    const int contact = cv::countNonZero(ring & covered);
    const int under = cv::countNonZero(painted & covered);
    if (contact < 3 || under > 0.05 * contact) continue;
    // Hidden: the covered regions (8-connected, off its paint) that its outline meets, and their soft edge.
    cv::Mat comp;
    const int n = cv::connectedComponents(covered & ~painted, comp, 8, CV_32S);
    std::vector<char> meets(n, 0);
    for (int y = 0; y < ring.rows; ++y) {
      const uchar* r = ring.ptr<uchar>(y);
      const int* c = comp.ptr<int>(y);
      for (int x = 0; x < ring.cols; ++x)
        if (r[x] && c[x] > 0) meets[c[x]] = 1;
    }
    cv::Mat keep = cv::Mat::zeros(comp.size(), CV_8U);
    for (int y = 0; y < comp.rows; ++y) {
      const int* c = comp.ptr<int>(y);
      uchar* kp = keep.ptr<uchar>(y);
      for (int x = 0; x < comp.cols; ++x) kp[x] = c[x] > 0 && meets[c[x]] ? 255 : 0;
    }
    cv::dilate(keep, keep, cv::Mat());
    // All of the paint it lacks there is hidden, not only the front's share of the pixel: on the front's
    // soft edge (alpha 128..255) the layer is cut whole, and a part-seen pixel would read as its outline.
    cv::Mat h = 255 - alpha;
    h.setTo(0, (front == 0) | (keep == 0));
    if (cv::countNonZero(h) > 0) out[l] = h;
  }
  return out;
}

// Joins each held junction's two points: where they meet, by share_a (the part of the gap layer_a's
// point closes: 0.5 = halfway, 1 = layer_a's point moves onto layer_b's, for a point only b shows).
void stitch(const PreparedPuppet& pp, std::vector<Points>& d, const std::vector<bool>& held, const std::vector<double>& share_a) {
  for (size_t i = 0; i < pp.puppet.junctions.size(); ++i) {
    if (!held[i]) continue;
    const Junction& j = pp.puppet.junctions[i];
    const auto& [at_a, at_b] = pp.junction_at[i];
    const Eigen::Vector2d qa = deform_point(pp.meshes[j.layer_a], d[j.layer_a], at_a);
    const Eigen::Vector2d qb = deform_point(pp.meshes[j.layer_b], d[j.layer_b], at_b);
    const Eigen::Vector2d meet = qa + share_a[i] * (qb - qa);
    move_point(pp.meshes[j.layer_a], d[j.layer_a], at_a, meet - qa);
    move_point(pp.meshes[j.layer_b], d[j.layer_b], at_b, meet - qb);
  }
}

bool hidden_at(const cv::Mat& hidden, const Eigen::Vector2d& q) {  // q: frame pixels
  if (hidden.empty()) return false;
  const int x = static_cast<int>(std::floor(q.x())), y = static_cast<int>(std::floor(q.y()));
  return x >= 0 && y >= 0 && x < hidden.cols && y < hidden.rows && hidden.at<uchar>(y, x) >= 128;
}

// How far a layer's template alpha (CV_8U) moved by f is from the frame layer's alpha over the frame
// pixels it shows (hidden < 128), summed over `box` (frame pixels). Pixel centres at +0.5 on both sides.
double seen_mismatch(const cv::Mat& talpha, const cv::Mat& frame_rgba, const cv::Mat& hidden, const Affine& f,
                     cv::Rect box) {
  cv::Mat moved;
  const Eigen::Vector2d off = f.a * Eigen::Vector2d(0.5, 0.5) + f.t - Eigen::Vector2d(0.5 + box.x, 0.5 + box.y);
  const cv::Matx23d m(f.a(0, 0), f.a(0, 1), off.x(), f.a(1, 0), f.a(1, 1), off.y());
  cv::warpAffine(talpha, moved, m, box.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT, 0);
  double sum = 0;
  for (int y = 0; y < box.height; ++y) {
    const uchar* t = moved.ptr<uchar>(y);
    const cv::Vec4b* fr = frame_rgba.ptr<cv::Vec4b>(y + box.y) + box.x;
    const uchar* h = hidden.empty() ? nullptr : hidden.ptr<uchar>(y + box.y) + box.x;
    for (int x = 0; x < box.width; ++x)
      if (!h || h[x] < 128) sum += std::abs(static_cast<int>(t[x]) - static_cast<int>(fr[x][3]));
  }
  return sum;
}

// The frame vertices of a layer that land on its own paint in the frame (alpha >= 128).
std::vector<int> seen_vertices(const Points& d, const cv::Mat& frame_rgba) {
  std::vector<int> seen;
  for (int v = 0; v < d.rows(); ++v) {
    const int x = static_cast<int>(std::floor(d(v, 0))), y = static_cast<int>(std::floor(d(v, 1)));
    if (x >= 0 && y >= 0 && x < frame_rgba.cols && y < frame_rgba.rows && frame_rgba.at<cv::Vec4b>(y, x)[3] >= 128)
      seen.push_back(v);
  }
  return seen;
}

// The long axis of a layer's rest lattice (unit, template pixels): the direction it is stretched in.
Eigen::Vector2d long_axis(const Points& rest) {
  const Eigen::RowVector2d mean = rest.colwise().mean();
  const Eigen::MatrixXd centred = rest.rowwise() - mean;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(centred.transpose() * centred);
  return eig.eigenvectors().col(1);  // the larger eigenvalue's
}

// A junction whose point on one layer lies under a layer in front there (the cut layer's end is not
// painted): where the other layer's point is, to within the tolerance across the cut layer's long axis
// and a stretch of [1/1.25, 1.25] along it from its seen middle.
struct HiddenEnd {
  size_t junction;
  int side;                 // 0: layer_a's point is hidden, 1: layer_b's
  Eigen::Vector2d point;    // the cut layer's point (template pixels)
  Eigen::Vector2d partner;  // the other layer's point in the frame
};

// A cut layer's start and its seen vertices' extent along its long axis (frame pixels).
struct CutStart {
  Affine rigid;
  Eigen::Vector2d axis, across, middle;  // axis: the start's long axis; middle: its seen vertices' mean
  double lo = 0, hi = 0;                 // the seen vertices' extent along the axis
  double scale = 1;                      // the start's scale
};

bool cut_start(const LatticeMesh& mesh, const cv::Mat& frame_rgba, const Points& d, CutStart& c) {
  const std::vector<int> seen = seen_vertices(d, frame_rgba);
  if (seen.size() < 4) return false;
  c.rigid = fit_affine(mesh.rest, d);
  c.axis = (c.rigid.a * long_axis(mesh.rest)).normalized();
  c.across = Eigen::Vector2d(-c.axis.y(), c.axis.x());
  c.scale = std::sqrt(std::abs(c.rigid.a.determinant()));
  c.middle = Eigen::Vector2d::Zero();
  c.lo = std::numeric_limits<double>::infinity(), c.hi = -c.lo;
  for (int v : seen) {
    c.middle += d.row(v).transpose();
    c.lo = std::min(c.lo, d.row(v).dot(c.axis)), c.hi = std::max(c.hi, d.row(v).dot(c.axis));
  }
  c.middle /= static_cast<double>(seen.size());
  return true;
}

// The start stretched k times along its axis about the position o on it, and w times across it.
Affine stretched(const CutStart& c, double k, double o, double w) {
  const Eigen::Matrix2d s = Eigen::Matrix2d::Identity() + (k - 1) * c.axis * c.axis.transpose() +
                            (w - 1) * c.across * c.across.transpose();
  Affine g;
  g.a = s * c.rigid.a;
  g.t = s * (c.rigid.t - c.middle) + c.middle + (k - 1) * (c.middle.dot(c.axis) - o) * c.axis;
  return g;
}

// Each fit's seen_mismatch, over one box that holds all of them; false when none can be compared.
bool seen_mismatches(const Layer& layer, const LatticeMesh& mesh, const cv::Mat& frame_rgba, const cv::Mat& hidden,
                     const std::vector<Affine>& fits, std::vector<double>& mismatch) {
  const Eigen::Vector2d lo = mesh.rest.colwise().minCoeff(), hi = mesh.rest.colwise().maxCoeff();
  cv::Rect box;
  for (const Affine& g : fits)
    for (const Eigen::Vector2d& corner : {lo, hi, Eigen::Vector2d(lo.x(), hi.y()), Eigen::Vector2d(hi.x(), lo.y())}) {
      const Eigen::Vector2d c = g.a * corner + g.t;
      const cv::Rect px(static_cast<int>(std::floor(c.x())) - 2, static_cast<int>(std::floor(c.y())) - 2, 5, 5);
      box = box.area() ? (box | px) : px;
    }
  box &= cv::Rect(cv::Point(0, 0), frame_rgba.size());
  if (box.area() == 0) return false;
  cv::Mat talpha;
  cv::extractChannel(layer.rgba, talpha, 3);
  mismatch.resize(fits.size());
  for (size_t i = 0; i < fits.size(); ++i) mismatch[i] = seen_mismatch(talpha, frame_rgba, hidden, fits[i], box);
  return true;
}

// The cut layer's start stretched along its long axis so that its hidden point lands on the partner's,
// about a point of its seen part (its far seen end, a quarter or half of the way to the hidden point),
// its width the start's, the figure's or 10 % off (the start's scale may have come from its length):
// the fit whose view agrees best with the paint the frame shows. Returns false when none agrees within
// 25 % as well as the unstretched start (a torso is not stretched to an arm); the seen paint cannot
// tell a part the artist moved apart along its axis from one painted longer.
bool stretch_to_hidden_end(const Layer& layer, const LatticeMesh& mesh, const cv::Mat& frame_rgba, const cv::Mat& hidden,
                           const CutStart& c, const HiddenEnd& end, double figure_scale, Affine& out) {
  const Eigen::Vector2d q = c.rigid.a * end.point + c.rigid.t;
  const double sign = (q - c.middle).dot(c.axis) < 0 ? -1 : 1;  // along the axis towards the hidden end
  const double from_q = sign * q.dot(c.axis), to_q = sign * end.partner.dot(c.axis), far = sign > 0 ? c.lo : -c.hi;
  std::vector<Affine> fits = {c.rigid};
  for (double share : {0.0, 0.25, 0.5}) {
    const double o = far + share * (from_q - far);  // along sign * axis
    if (from_q - o < 1) continue;
    const double k = (to_q - o) / (from_q - o);
    if (!(k > 0)) continue;
    for (double w : {1.0, figure_scale / c.scale, 1 / 1.1, 1.1}) fits.push_back(stretched(c, k, sign * o, w));
  }
  std::vector<double> mismatch;
  if (fits.size() < 2 || !seen_mismatches(layer, mesh, frame_rgba, hidden, fits, mismatch)) return false;
  const int stretch = static_cast<int>(std::min_element(mismatch.begin() + 1, mismatch.end()) - mismatch.begin());
  if (mismatch[stretch] > 1.25 * mismatch[0]) return false;
  out = fits[stretch];
  return true;
}

// Which junctions hold in this frame (see RegistrationParams::junction_tolerance), both layers placed by
// their own alpha (`fitted`); a cut layer whose one hidden end is held is stretched to it
// (stretch_to_hidden_end, kept as its reference shape) and stitched onto it alone (share_a).
void hold_junctions(const PreparedPuppet& pp, const std::vector<cv::Mat>& frame_layers, const std::vector<cv::Mat>& hidden,
                    const std::vector<char>& fitted, double figure_scale, const RegistrationParams& params, std::vector<Points>& d,
                    std::vector<Eigen::Matrix2d>& reference, std::vector<bool>& held, std::vector<double>& share_a) {
  const size_t nj = pp.puppet.junctions.size();
  const int nl = static_cast<int>(d.size());
  held.assign(nj, true);
  share_a.assign(nj, 0.5);
  if (params.junction_tolerance <= 0) return;
  std::vector<std::vector<HiddenEnd>> ends(nl);  // per cut layer
  std::vector<CutStart> starts(nl);              // per cut layer, once: its seen vertices and start fit
  std::vector<signed char> started(nl, -1);      // -1 not yet asked, 0 too little seen, 1 in starts
  for (size_t i = 0; i < nj; ++i) {
    const Junction& jn = pp.puppet.junctions[i];
    const int layer[2] = {jn.layer_a, jn.layer_b};
    const Eigen::Vector2d q[2] = {deform_point(pp.meshes[layer[0]], d[layer[0]], pp.junction_at[i].first),
                                  deform_point(pp.meshes[layer[1]], d[layer[1]], pp.junction_at[i].second)};
    if (fitted[layer[0]] && fitted[layer[1]]) held[i] = (q[0] - q[1]).norm() <= params.junction_tolerance;
    bool cut[2];
    for (int s = 0; s < 2; ++s) cut[s] = hidden_at(hidden[layer[s]], q[s]) || hidden_at(hidden[layer[s]], q[1 - s]);
    if (cut[0] == cut[1]) continue;  // both seen (the distance says) or both hidden (nothing better known)
    const int c = cut[0] ? 0 : 1, l = layer[c];
    if (started[l] < 0) started[l] = cut_start(pp.meshes[l], frame_layers[l], d[l], starts[l]);
    if (!started[l]) continue;
    const CutStart& start = starts[l];
    const Eigen::Vector2d reach = q[c] - start.middle, gap = q[1 - c] - start.middle;
    if (std::abs(reach.dot(start.axis)) < 2 * params.junction_tolerance) continue;  // a point mid-layer: the distance says
    const double along = gap.dot(start.axis) / reach.dot(start.axis), across = std::abs((gap - reach).dot(start.across));
    if (across <= params.junction_tolerance && along >= 1 / 1.25 && along <= 1.25)
      ends[l].push_back({i, c, c == 0 ? jn.point_a : jn.point_b, q[1 - c]});
  }
  for (int l = 0; l < nl; ++l) {
    Affine f;
    // One end hidden (both: nothing says the length).
    if (ends[l].size() != 1 || !stretch_to_hidden_end(pp.puppet.layers[l], pp.meshes[l], frame_layers[l], hidden[l],
                                                      starts[l], ends[l][0], figure_scale, f))
      continue;
    d[l] = (pp.meshes[l].rest * f.a.transpose()).rowwise() + f.t.transpose();
    if (params.affine_reference) reference[l] = f.a;
    held[ends[l][0].junction] = true;
    share_a[ends[l][0].junction] = ends[l][0].side == 0 ? 1.0 : 0.0;
  }
}

}  // namespace

PreparedPuppet prepare_puppet(const Puppet& puppet, int cell_size, int levels) {
  validate_puppet(puppet);
  if (levels < 1 || levels > 5) bad("prepare_puppet: levels must be in 1..5");
  PreparedPuppet pp;
  pp.puppet = puppet;
  pp.levels = levels;
  const size_t nl = puppet.layers.size();
  pp.meshes.resize(nl);
  pp.features.resize(nl);
  pp.roi_origin.resize(nl);
  pp.attachment_at.resize(nl);
  pp.attachment_weight.resize(nl);
  pp.vertex_cells.resize(nl);
  pp.textured.resize(nl);
#pragma omp parallel for schedule(dynamic)
  for (int l = 0; l < static_cast<int>(nl); ++l) {
    const Layer& layer = puppet.layers[l];
    LatticeMesh& mesh = pp.meshes[l];
    mesh = build_lattice_mesh(layer.rgba, cell_size, 2, layer.name);
    const Eigen::Vector2d lo = mesh.rest.colwise().minCoeff(), hi = mesh.rest.colwise().maxCoeff();
    const cv::Rect roi = cv::Rect(cv::Point(static_cast<int>(lo.x()) - kTemplatePad, static_cast<int>(lo.y()) - kTemplatePad),
                                  cv::Point(static_cast<int>(hi.x()) + kTemplatePad, static_cast<int>(hi.y()) + kTemplatePad)) &
                         cv::Rect(0, 0, puppet.width, puppet.height);
    pp.roi_origin[l] = roi.tl();
    const cv::Mat labels = layer.labels.empty() ? cv::Mat() : layer.labels(roi);
    for (int lv = 0; lv < levels; ++lv) pp.features[l].push_back(layer_features(layer.rgba(roi), labels, level_sigma(lv)));
    for (const Attachment& a : layer.attachments) pp.attachment_at[l].push_back(locate(mesh, a.point));
    pp.textured[l] = textured_paint(layer.rgba);
    {
      // Distance of each attachment from the layer's painted pixels (0 on them).
      cv::Mat alpha, outside, dist;
      cv::extractChannel(layer.rgba, alpha, 3);
      outside = alpha < 128;
      cv::distanceTransform(outside, dist, cv::DIST_L2, cv::DIST_MASK_PRECISE);
      const double s = std::max<double>(mesh.cell_size, 0.02 * std::max(puppet.width, puppet.height));
      for (const Attachment& a : layer.attachments) {
        const int x = std::clamp(static_cast<int>(std::floor(a.point.x())), 0, dist.cols - 1);
        const int y = std::clamp(static_cast<int>(std::floor(a.point.y())), 0, dist.rows - 1);
        const double dd = dist.at<float>(y, x);
        pp.attachment_weight[l].push_back(1.0 / (1.0 + (dd / s) * (dd / s)));
      }
    }
    pp.vertex_cells[l].resize(mesh.rest.rows());
    for (int c = 0; c < mesh.cells.rows(); ++c)
      for (int k = 0; k < 4; ++k) pp.vertex_cells[l][mesh.cells(c, k)].emplace_back(c, k);
  }
  for (const Junction& j : puppet.junctions)
    pp.junction_at.emplace_back(locate(pp.meshes[j.layer_a], j.point_a), locate(pp.meshes[j.layer_b], j.point_b));
  return pp;
}

namespace {

// initial_deformation, and the scale of the whole figure's similarity fit (all attachments at once:
// steadier than one layer's, whose two joints on a short bone can be noisy).
std::vector<Points> skeleton_start(const PreparedPuppet& pp, const Points& so, double* figure_scale) {
  const auto& layers = pp.puppet.layers;
  if (so.rows() != pp.puppet.joint_count)
    bad("source_joints: expected " + std::to_string(pp.puppet.joint_count) + " joints, got " + std::to_string(so.rows()));
  std::vector<Eigen::Vector2d> all_src, all_dst;
  std::vector<Similarity> fit(layers.size());
  std::vector<bool> fitted(layers.size(), false);
  for (size_t l = 0; l < layers.size(); ++l) {
    std::vector<Eigen::Vector2d> src, dst;
    for (const Attachment& a : layers[l].attachments)
      if (so.row(a.joint).allFinite()) src.push_back(a.point), dst.push_back(so.row(a.joint).transpose());
    all_src.insert(all_src.end(), src.begin(), src.end());
    all_dst.insert(all_dst.end(), dst.begin(), dst.end());
    fitted[l] = fit_similarity(src, dst, fit[l]);
  }
  Similarity global;
  fit_similarity(all_src, all_dst, global);  // identity when nothing is attached
  std::vector<Points> d(layers.size());
  for (size_t l = 0; l < layers.size(); ++l) {
    const Similarity& s = fitted[l] ? fit[l] : global;
    d[l] = ((pp.meshes[l].rest * s.a.transpose()).rowwise() + s.t.transpose());
  }
  if (figure_scale) *figure_scale = std::sqrt(std::abs(global.a.determinant()));
  return d;
}

}  // namespace

std::vector<Points> initial_deformation(const PreparedPuppet& pp, const Points& so) { return skeleton_start(pp, so, nullptr); }

Points stylized_joints(const PreparedPuppet& pp, const std::vector<Points>& d) {
  const int nj = pp.puppet.joint_count;
  Points sum = Points::Zero(nj, 2);
  std::vector<double> count(nj, 0);
  for (size_t l = 0; l < pp.puppet.layers.size(); ++l) {
    const auto& atts = pp.puppet.layers[l].attachments;
    for (size_t a = 0; a < atts.size(); ++a) {
      const double w = pp.attachment_weight[l][a];
      sum.row(atts[a].joint) += w * deform_point(pp.meshes[l], d[l], pp.attachment_at[l][a]).transpose();
      count[atts[a].joint] += w;
    }
  }
  for (int j = 0; j < nj; ++j)
    sum.row(j) = count[j] > 0 ? (sum.row(j) / count[j]).eval()
                          : Eigen::RowVector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  return sum;
}

FrameRegistration register_frame(const PreparedPuppet& pp, const std::vector<cv::Mat>& frame_layers,
                                 const std::vector<cv::Mat>& frame_labels, const Points& source_joints,
                                 const std::vector<Pin>& pins, const RegistrationParams& params,
                                 const std::vector<Points>& init, const Progress& progress) {
  const int nl = static_cast<int>(pp.puppet.layers.size());
  if (static_cast<int>(frame_layers.size()) != nl)
    bad("frame_layers: the puppet has " + std::to_string(nl) + " layers, the frame gives " +
        std::to_string(frame_layers.size()));
  if (!frame_labels.empty() && static_cast<int>(frame_labels.size()) != nl)
    bad("frame_labels: expected none or one per layer (" + std::to_string(nl) + ")");
  for (int l = 0; l < nl; ++l) {
    const std::string who = "frame_layers[" + std::to_string(l) + "] ('" + pp.puppet.layers[l].name + "')";
    if (frame_layers[l].type() != CV_8UC4) bad(who + ": must be 8-bit RGBA");
    if (frame_layers[l].size() != frame_layers[0].size()) bad(who + ": size differs from the frame's first layer");
    if (!frame_labels.empty() && !frame_labels[l].empty() &&
        (frame_labels[l].type() != CV_32S || frame_labels[l].size() != frame_layers[l].size()))
      bad("frame_labels[" + std::to_string(l) + "]: must be int32 of the frame size");
  }
  if (params.levels < 1 || params.levels > pp.levels)
    bad("params.levels: must be in 1.." + std::to_string(pp.levels) + " (the puppet was prepared for that many)");
  if (params.search_radius < 1 || params.fine_search_radius < 1 || params.regularize_passes < 0 || params.max_iterations < 1 ||
      params.untangle_passes < 0 || params.stall_count < 0 ||
      !(params.stop_quantile >= 0 && params.stop_quantile <= 1))
    bad("params: search_radius, fine_search_radius and max_iterations must be >= 1, regularize_passes, untangle_passes and "
        "stall_count >= 0, "
        "stop_quantile in [0, 1]");
  for (const Pin& p : pins)
    if (p.layer < 0 || p.layer >= nl || p.vertex < 0 || p.vertex >= pp.meshes[p.layer].rest.rows())
      bad("pins: pin on layer " + std::to_string(p.layer) + " vertex " + std::to_string(p.vertex) + " does not exist");

  FrameRegistration out;
  double figure_scale = 1;
  if (init.empty()) {
    out.deformed = skeleton_start(pp, source_joints, &figure_scale);
  } else {
    if (static_cast<int>(init.size()) != nl) bad("init: expected one vertex array per layer");
    for (int l = 0; l < nl; ++l)
      if (init[l].rows() != pp.meshes[l].rest.rows()) bad("init[" + std::to_string(l) + "]: vertex count differs from the mesh");
    if (source_joints.rows() != pp.puppet.joint_count) bad("source_joints: wrong joint count");
    out.deformed = init;
  }
  std::vector<Points>& d = out.deformed;
  out.reference.assign(nl, Eigen::Matrix2d::Identity());
  // Per layer, the frame pixels it does not show but a layer in front covers (empty: none).
  out.hidden = hidden_masks(pp, frame_layers);
  const std::vector<cv::Mat>& hidden = out.hidden;
  std::vector<char> fitted_alone(nl, 0);  // the layer's start came from its own painted alpha
  if (init.empty() && params.affine_start) {
    // Each layer's affine start from its own alpha, kept as its reference shape (see RegistrationParams).
#pragma omp parallel for schedule(dynamic)
    for (int l = 0; l < nl; ++l) {
      Affine fitted;
      const Affine start = fit_affine(pp.meshes[l].rest, d[l]);
      if (!affine_alignment(pp.puppet.layers[l].rgba, frame_layers[l], hidden[l], start, figure_scale, params.affine_max_stretch,
                            params.outline_stretch, params.texture_stretch && pp.textured[l], fitted))
        continue;
      d[l] = (pp.meshes[l].rest * fitted.a.transpose()).rowwise() + fitted.t.transpose();
      if (params.affine_reference) out.reference[l] = fitted.a;
      fitted_alone[l] = 1;
    }
  }
  // Junctions the frame shows joined: both layers placed by their own alpha put the two points together.
  std::vector<double> share_a;
  hold_junctions(pp, frame_layers, hidden, fitted_alone, figure_scale, params, d, out.reference, out.junction_held, share_a);
  apply_pins(d, pins);

  const cv::Size fsize = frame_layers[0].size();
  for (int level = params.levels - 1; level >= 0; --level) {
    progress.throw_if_cancelled();
    // Frame features of this level, per layer over the bounding box of its content.
    std::vector<FrameFeatures> ff(nl);
#pragma omp parallel for schedule(dynamic)
    for (int l = 0; l < nl; ++l) {
      cv::Mat alpha;
      cv::extractChannel(frame_layers[l], alpha, 3);
      const cv::Rect box = cv::boundingRect(alpha > 0);
      if (box.area() == 0) continue;
      const cv::Rect roi = cv::Rect(box.x - kFramePad, box.y - kFramePad, box.width + 2 * kFramePad,
                                    box.height + 2 * kFramePad) & cv::Rect(cv::Point(0, 0), fsize);
      const bool has_labels = !frame_labels.empty() && !frame_labels[l].empty() && !pp.puppet.layers[l].labels.empty();
      ff[l].feat = layer_features(frame_layers[l](roi), has_labels ? frame_labels[l](roi) : cv::Mat(), level_sigma(level),
                                  hidden[l].empty() ? cv::Mat() : hidden[l](roi));
      ff[l].origin = roi.tl();
      ff[l].empty = false;
      ff[l].labels = has_labels;
    }
    // Template blocks that carry an edge; the flattened (layer, block) list is the parallel unit.
    std::vector<LevelGeometry> geom(nl);
    std::vector<std::vector<Block>> blocks(nl);
    std::vector<std::pair<int, int>> work;
    for (int l = 0; l < nl; ++l) {
      geom[l] = level_geometry(level, pp.meshes[l].cell_size);
      if (ff[l].empty) continue;
      blocks[l] = edge_blocks(pp, l, level, geom[l], params);
      for (int b = 0; b < static_cast<int>(blocks[l].size()); ++b) work.emplace_back(l, b);
    }
    // The full search range at the coarsest level; finer levels only refine what it found.
    const int radius = level == params.levels - 1 ? params.search_radius : std::min(params.search_radius, params.fine_search_radius);
    // Each block's push and its matching cost where the lattice has it now; returns the mean cost.
    std::vector<Eigen::Vector2d> shift(work.size());
    std::vector<double> cost(work.size());
    auto match_blocks = [&]() {
#pragma omp parallel for schedule(static)
      for (int w = 0; w < static_cast<int>(work.size()); ++w) {
        const auto [l, b] = work[w];
        const Block& blk = blocks[l][b];
        Eigen::Matrix2d jac = Eigen::Matrix2d::Zero();
        for (const auto& [cell, corner] : pp.vertex_cells[l][blk.vertex]) jac += corner_jacobian(pp.meshes[l], d[l], cell, corner);
        jac /= static_cast<double>(pp.vertex_cells[l][blk.vertex].size());
        const cv::Vec4f wts(1.f, static_cast<float>(params.color_weight),
                            ff[l].labels ? static_cast<float>(params.label_weight) : 0.f, 0.f);
        shift[w] = confident_push(push_vertex(blk, geom[l], radius, d[l].row(blk.vertex).transpose(), jac, ff[l], wts, params, &cost[w]),
                                  blk.tensor, jac, params.aperture_damping);
      }
      double sum = 0;  // summed in a fixed order: the same for any thread count
      for (double c : cost) sum += c;
      return work.empty() ? 0.0 : sum / static_cast<double>(work.size());
    };
    // Convergence on the data term: the level stops once the mean block matching cost of its lattice
    // (measured before each push) has not improved on the level's lowest for stall_count pushes --
    // block matches that only jitter around the optimum would otherwise random-walk the lattice
    // (flat parts, where nothing but the outline holds the interior).
    double lowest_cost = std::numeric_limits<double>::infinity();
    int stall = 0;
    int calm = 0;
    out.level_iterations.push_back(0);
    for (int it = 0; it < params.max_iterations; ++it) {
      progress.throw_if_cancelled();
      const double c = match_blocks();  // the cost of the lattice before this push
      stall = c < lowest_cost ? 0 : stall + 1;
      lowest_cost = std::min(lowest_cost, c);
      if (params.stall_count > 0 && stall >= params.stall_count) break;
      const std::vector<Points> before = d;
      for (size_t w = 0; w < work.size(); ++w) {
        const auto [l, b] = work[w];
        d[l].row(blocks[l][b].vertex) += shift[w].transpose();
      }
      apply_pins(d, pins);
      for (int pass = 0; pass < params.regularize_passes; ++pass) {
        for (int l = 0; l < nl; ++l) regularize(pp.meshes[l], pp.vertex_cells[l].data(), out.reference[l], d[l]);
        stitch(pp, d, out.junction_held, share_a);
        apply_pins(d, pins);
      }
      // The push that survives regularisation (sub-pixel block matches jitter, the mesh settles),
      // as a high quantile: a long part sliding along its axis is pushed by its few end blocks only.
      std::vector<double> moved;
      for (const auto& [l, b] : work) moved.push_back((d[l].row(blocks[l][b].vertex) - before[l].row(blocks[l][b].vertex)).norm());
      if (moved.empty()) {
        out.final_mean_push = 0;
      } else {
        auto q = moved.begin() + static_cast<long>(params.stop_quantile * (moved.size() - 1));
        std::nth_element(moved.begin(), q, moved.end());
        out.final_mean_push = *q;
      }
      ++out.iterations;
      ++out.level_iterations.back();
      progress.report((params.levels - 1 - level + (it + 1.0) / params.max_iterations) / params.levels);
      calm = out.final_mean_push < params.stop_push ? calm + 1 : 0;
      if (calm >= params.stop_count) break;
    }
    // A cut layer's reference shape from the part of it the frame shows, as registered at this level:
    // its hidden part, held by the shape matching alone, then follows the seen part's stretch rather
    // than the start's rigid shape.
    if (level > 0 && params.affine_reference)
      for (int l = 0; l < nl; ++l) {
        if (hidden[l].empty() || !fitted_alone[l]) continue;
        const std::vector<int> seen = seen_vertices(d[l], frame_layers[l]);
        if (seen.size() < 8) continue;
        Points rest(seen.size(), 2), now(seen.size(), 2);
        for (size_t i = 0; i < seen.size(); ++i) rest.row(i) = pp.meshes[l].rest.row(seen[i]), now.row(i) = d[l].row(seen[i]);
        const Affine f = fit_affine(rest, now);
        if (f.a.determinant() <= 0) continue;
        const Eigen::JacobiSVD<Eigen::Matrix2d> svd(f.a);  // no more elongated than an affine start may be
        const double sc = std::sqrt(f.a.determinant());
        if (svd.singularValues()(0) > sc * params.affine_max_stretch || svd.singularValues()(1) < sc / params.affine_max_stretch)
          continue;
        out.reference[l] = f.a;
      }
  }
  if (params.untangle_passes > 0) {
    std::vector<std::vector<int>> pinned(nl);
    for (const Pin& p : pins) pinned[p.layer].push_back(p.vertex);
    for (int l = 0; l < nl; ++l) untangle(pp.meshes[l], pp.vertex_cells[l].data(), out.reference[l], d[l], params.untangle_passes, pinned[l]);
  }
  out.stylized_joints = stylized_joints(pp, d);
  progress.report(1.0);
  return out;
}

}  // namespace toonsynth
