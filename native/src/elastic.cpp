#include "toonsynth/elastic.hpp"

#include <omp.h>

#include <Eigen/Sparse>
#include <atomic>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

namespace toonsynth::elastic {
namespace {

[[noreturn]] void bad(const std::string& name, const std::string& what) {
  throw std::invalid_argument(name + ": " + what);
}

std::string size_str(const cv::Mat& m) {
  return std::to_string(m.rows) + " x " + std::to_string(m.cols) + " x " + std::to_string(m.channels());
}

void check_map(const cv::Mat& map, const std::string& name) {
  if (map.empty()) bad(name, "is empty");
  if (map.type() != CV_32FC2) bad(name, "expected an H x W x 2 float32 map, got " + size_str(map));
}

void check_same_size(const cv::Mat& a, const cv::Mat& b, const std::string& name_a, const std::string& name_b) {
  if (a.size() != b.size())
    bad(name_b, "size " + std::to_string(b.rows) + " x " + std::to_string(b.cols) + " does not match " + name_a +
                    " " + std::to_string(a.rows) + " x " + std::to_string(a.cols));
}

// The alpha value at which a single-channel mask (uint8, uint16 or float32) counts as inside.
double mask_half(const cv::Mat& alpha, const std::string& name) {
  if (alpha.empty()) bad(name, "is empty");
  if (alpha.channels() != 1) bad(name, "expected a single-channel mask, got " + size_str(alpha));
  switch (alpha.depth()) {
    case CV_8U: return 127.5;
    case CV_16U: return 32767.5;
    case CV_32F: return 0.5;
  }
  bad(name, "mask must be uint8, uint16 or float32");
}

// A mask as 0/255: inside where alpha >= half.
cv::Mat binary_mask(const cv::Mat& alpha, const std::string& name) {
  const double half = mask_half(alpha, name);
  cv::Mat inside = alpha >= half;
  return inside;
}

// Grows box (x0, y0, x1, y1 inclusive) by the pixels p where inside(p) holds,
// scanning each row from both ends.
template <typename T, typename Inside>
void grow_box(const cv::Mat& image, Inside inside, int box[4]) {
  for (int i = 0; i < image.rows; ++i) {
    const T* p = image.ptr<T>(i);
    int first = 0, last = image.cols - 1;
    while (first < image.cols && !inside(p[first])) ++first;
    if (first == image.cols) continue;
    while (!inside(p[last])) --last;
    box[0] = std::min(box[0], first), box[1] = std::min(box[1], i);
    box[2] = std::max(box[2], last), box[3] = std::max(box[3], i);
  }
}

cv::Mat labels_s32(const cv::Mat& labels, const std::string& name) {
  if (labels.channels() != 1 ||
      (labels.depth() != CV_8U && labels.depth() != CV_16U && labels.depth() != CV_32S))
    bad(name, "expected a single-channel uint8, uint16 or int32 label map, got " + size_str(labels));
  cv::Mat out;
  labels.convertTo(out, CV_32S);
  return out;
}

template <typename T>
void rectify_typed(const cv::Mat& src, const cv::Mat& map, Interp interp, cv::Mat& dst) {
  const int channels = src.channels();
  const int alpha = (channels == 2 || channels == 4) ? channels - 1 : -1;
  const int w = src.cols, h = src.rows;
  for (int i = 0; i < map.rows; ++i) {
    const cv::Vec2f* m = map.ptr<cv::Vec2f>(i);
    T* out = dst.ptr<T>(i);
    for (int j = 0; j < map.cols; ++j, out += channels) {
      const float x = m[j][0] - 0.5f, y = m[j][1] - 0.5f;  // array-index coordinates
      if (!(std::isfinite(x) && std::isfinite(y))) continue;
      if (interp == Interp::Nearest) {
        const int c = static_cast<int>(std::floor(x + 0.5f)), r = static_cast<int>(std::floor(y + 0.5f));
        if (c < 0 || r < 0 || c >= w || r >= h) continue;
        const T* in = src.ptr<T>(r) + c * channels;
        for (int k = 0; k < channels; ++k) out[k] = in[k];
        continue;
      }
      const float fx0 = std::floor(x), fy0 = std::floor(y);
      if (fx0 < -1 || fy0 < -1 || fx0 >= w || fy0 >= h) continue;
      const int c0 = static_cast<int>(fx0), r0 = static_cast<int>(fy0);
      const float fx = x - fx0, fy = y - fy0;
      if (fx == 0 && fy == 0) {  // exactly on a pixel centre: copy, so identity maps are exact
        if (c0 < 0 || r0 < 0) continue;
        const T* in = src.ptr<T>(r0) + c0 * channels;
        for (int k = 0; k < channels; ++k) out[k] = in[k];
        continue;
      }
      float acc[4] = {0, 0, 0, 0}, acc_alpha = 0;
      const float wts[4] = {(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy};
      float plain[4] = {0, 0, 0, 0};
      for (int n = 0; n < 4; ++n) {
        const int r = r0 + (n >> 1), c = c0 + (n & 1);
        if (wts[n] == 0 || r < 0 || c < 0 || r >= h || c >= w) continue;  // outside: transparent black
        const T* in = src.ptr<T>(r) + c * channels;
        const float wa = alpha >= 0 ? wts[n] * static_cast<float>(in[alpha]) : wts[n];
        for (int k = 0; k < channels; ++k) {
          acc[k] += wa * static_cast<float>(in[k]);
          plain[k] += wts[n] * static_cast<float>(in[k]);
        }
        acc_alpha += wa;
      }
      for (int k = 0; k < channels; ++k) {
        float v;
        if (alpha < 0) v = acc[k];
        else if (k == alpha) v = plain[k];
        else v = acc_alpha > 0 ? acc[k] / acc_alpha : plain[k];  // colour premultiplied by alpha
        out[k] = cv::saturate_cast<T>(v);
      }
    }
  }
}

// Alpha as float32 coverage in [0, 1].
cv::Mat coverage(const cv::Mat& alpha) {
  cv::Mat c;
  alpha.convertTo(c, CV_32F, alpha.depth() == CV_8U ? 1.0 / 255 : alpha.depth() == CV_16U ? 1.0 / 65535 : 1.0);
  cv::patchNaNs(c, 0);  // a NaN alpha counts as transparent
  return c;
}

// Straight luminance in [0, 1] of an RGBA or gray + alpha image (any of rectify's dtypes), CV_32F.
cv::Mat luminance(const cv::Mat& image) {
  cv::Mat f, lum;
  image.convertTo(f, CV_32F, image.depth() == CV_8U ? 1.0 / 255 : image.depth() == CV_16U ? 1.0 / 65535 : 1.0);
  if (f.channels() == 4)
    cv::transform(f, lum, cv::Matx14f(0.299f, 0.587f, 0.114f, 0.f));
  else
    cv::extractChannel(f, lum, 0);
  cv::patchNaNs(lum, 0);
  return lum;
}

// Signed distance (px) to the region boundary, negative inside. From the binary region alone the
// boundary lies half-way between pixels; with anti-aliased coverage it is moved to where alpha crosses
// one half between neighbouring pixel centres (linear interpolation), as a correction spread from the
// boundary pixels into the band by normalised Gaussian convolution.
cv::Mat signed_distance(const cv::Mat& inside8, const cv::Mat& cover = cv::Mat()) {
  cv::Mat d_in, d_out, outside8;
  cv::bitwise_not(inside8, outside8);
  cv::distanceTransform(inside8, d_in, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  cv::distanceTransform(outside8, d_out, cv::DIST_L2, cv::DIST_MASK_PRECISE);
  const float cap = static_cast<float>(inside8.rows + inside8.cols);
  cv::Mat sdf(inside8.size(), CV_32F);
  for (int i = 0; i < sdf.rows; ++i) {
    const uchar* in = inside8.ptr<uchar>(i);
    const float *di = d_in.ptr<float>(i), *dout = d_out.ptr<float>(i);
    float* s = sdf.ptr<float>(i);
    for (int j = 0; j < sdf.cols; ++j)
      s[j] = in[j] ? -std::min(di[j] - 0.5f, cap) : std::min(dout[j] - 0.5f, cap);
  }
  if (cover.empty()) return sdf;

  cv::Mat shift = cv::Mat::zeros(sdf.size(), CV_32F), weight = cv::Mat::zeros(sdf.size(), CV_32F);
  cv::Mat gx, gy;
  cv::Sobel(sdf, gx, CV_32F, 1, 0, 3);
  cv::Sobel(sdf, gy, CV_32F, 0, 1, 3);
  // A crossing between centres p and q (one inside, one outside) at distance t from the inside one:
  // the binary SDF put it at 0.5, so both pixels' distances move by 0.5 - t along the axis, i.e. by
  // (0.5 - t) |n . axis| along the normal n.
  auto crossing = [&](int i0, int j0, int i1, int j1, bool horizontal) {
    const float a0 = cover.at<float>(i0, j0), a1 = cover.at<float>(i1, j1);
    if ((a0 >= 0.5f) == (a1 >= 0.5f) || a0 == a1) return;
    const float a_in = std::max(a0, a1), a_out = std::min(a0, a1);
    if (a_in >= 1.f && a_out <= 0.f) return;  // a hard edge: the binary estimate is right
    const float t = (a_in - 0.5f) / (a_in - a_out);
    const float nx = gx.at<float>(i0, j0) + gx.at<float>(i1, j1), ny = gy.at<float>(i0, j0) + gy.at<float>(i1, j1);
    const float len = std::sqrt(nx * nx + ny * ny);
    if (len == 0) return;
    const float w = std::abs(horizontal ? nx : ny) / len;
    for (auto [i, j] : {std::pair{i0, j0}, std::pair{i1, j1}}) {
      shift.at<float>(i, j) += w * w * (0.5f - t);
      weight.at<float>(i, j) += w;
    }
  };
  for (int i = 0; i < sdf.rows; ++i)
    for (int j = 0; j < sdf.cols; ++j) {
      if (j + 1 < sdf.cols) crossing(i, j, i, j + 1, true);
      if (i + 1 < sdf.rows) crossing(i, j, i + 1, j, false);
    }
  cv::GaussianBlur(shift, shift, cv::Size(0, 0), 2.0);
  cv::GaussianBlur(weight, weight, cv::Size(0, 0), 2.0);
  for (int i = 0; i < sdf.rows; ++i) {
    float* s = sdf.ptr<float>(i);
    const float *sh = shift.ptr<float>(i), *w = weight.ptr<float>(i);
    for (int j = 0; j < sdf.cols; ++j)
      if (w[j] > 1e-4f) s[j] += sh[j] / w[j];
  }
  return sdf;
}

// One image pair to match: template image (a region's SDF, or the interior texture), rectified image
// with its gradient, and its weight. `where`: empty for an SDF (samples in the band around its zero
// set), else CV_8U, the template pixels sampled (texture).
struct Channel {
  cv::Mat sdf_template, sdf_rectified, grad_x, grad_y;
  double weight;
  cv::Mat where;
};

// Coverages are optional (sub-label regions are hard-edged).
Channel make_channel(const cv::Mat& template_inside, const cv::Mat& rectified_inside, double weight,
                     const cv::Mat& template_cover = cv::Mat(), const cv::Mat& rectified_cover = cv::Mat()) {
  Channel ch;
  ch.weight = weight;
  ch.sdf_template = signed_distance(template_inside, template_cover);
  // A light blur removes the staircase of distances to pixel sets, so gradients are smooth.
  cv::GaussianBlur(signed_distance(rectified_inside, rectified_cover), ch.sdf_rectified, cv::Size(5, 5), 1.0);
  cv::GaussianBlur(ch.sdf_template, ch.sdf_template, cv::Size(5, 5), 1.0);
  cv::Sobel(ch.sdf_rectified, ch.grad_x, CV_32F, 1, 0, 1, 0.5);
  cv::Sobel(ch.sdf_rectified, ch.grad_y, CV_32F, 0, 1, 1, 0.5);
  return ch;
}

// Luminance blurred by sigma inside its layer only (normalised convolution: the transparent outside,
// whose straight colour means nothing, does not darken the edge).
cv::Mat blurred_inside(const cv::Mat& lum, const cv::Mat& inside8, double sigma) {
  cv::Mat in, num, den;
  inside8.convertTo(in, CV_32F, 1.0 / 255);
  cv::GaussianBlur(lum.mul(in), num, cv::Size(0, 0), sigma);
  cv::GaussianBlur(in, den, cv::Size(0, 0), sigma);
  cv::Mat out = num / cv::max(den, 1e-3);
  out.setTo(0, den < 1e-3);
  return out;
}

// The interior texture as a channel (ResidualParams::texture_weight): template and rectified luminance
// blurred by sigma, scaled so the template's median gradient inside is 1 per px (a luminance residual
// then reads as pixels of displacement, as an SDF's does, whatever the paint's contrast), sampled where
// the template is textured (a gradient of half an 8-bit grey level per px) at least 2 sigma inside
// both outlines' reach (the outline is the SDF's). False when the layer is flat (too few such pixels).
bool texture_channel(const cv::Mat& t_lum, const cv::Mat& r_lum, const cv::Mat& t_inside, const cv::Mat& r_inside,
                     double sigma, double weight, Channel& ch) {
  const cv::Mat t = blurred_inside(t_lum, t_inside, sigma), r = blurred_inside(r_lum, r_inside, sigma);
  cv::Mat gx, gy, mag, core;
  cv::Sobel(t, gx, CV_32F, 1, 0, 1, 0.5);
  cv::Sobel(t, gy, CV_32F, 0, 1, 1, 0.5);
  cv::magnitude(gx, gy, mag);
  const int k = 2 * static_cast<int>(std::ceil(2 * sigma)) + 1;
  cv::erode(t_inside & r_inside, core, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(k, k)));
  ch.where = core & (mag > 0.5f / 255);  // half an 8-bit grey level per px: paint, not quantisation
  std::vector<float> g;
  for (int i = 0; i < mag.rows; ++i) {
    const float* m = mag.ptr<float>(i);
    const uchar* w = ch.where.ptr<uchar>(i);
    for (int j = 0; j < mag.cols; ++j)
      if (w[j]) g.push_back(m[j]);
  }
  if (g.size() < 64) return false;
  std::nth_element(g.begin(), g.begin() + g.size() / 2, g.end());
  const double scale = 1.0 / g[g.size() / 2];
  ch.sdf_template = t * scale;
  ch.sdf_rectified = r * scale;
  cv::Sobel(ch.sdf_rectified, ch.grad_x, CV_32F, 1, 0, 1, 0.5);
  cv::Sobel(ch.sdf_rectified, ch.grad_y, CV_32F, 0, 1, 1, 0.5);
  ch.weight = weight;
  return true;
}

// Bilinear sample of a CV_32F image at array-index coordinates, clamped to the border.
inline float sample(const cv::Mat& img, float x, float y) {
  x = std::min(std::max(x, 0.f), static_cast<float>(img.cols - 1));
  y = std::min(std::max(y, 0.f), static_cast<float>(img.rows - 1));
  const int c = std::min(static_cast<int>(x), img.cols - 2 < 0 ? 0 : img.cols - 2);
  const int r = std::min(static_cast<int>(y), img.rows - 2 < 0 ? 0 : img.rows - 2);
  const float fx = x - c, fy = y - r;
  const float* p0 = img.ptr<float>(r);
  const float* p1 = img.ptr<float>(std::min(r + 1, img.rows - 1));
  const int c1 = std::min(c + 1, img.cols - 1);
  return (1 - fy) * ((1 - fx) * p0[c] + fx * p0[c1]) + fy * ((1 - fx) * p1[c] + fx * p1[c1]);
}

inline void bspline(double t, double b[4]) {
  const double u = 1 - t;
  b[0] = u * u * u / 6;
  b[1] = (3 * t * t * t - 6 * t * t + 4) / 6;
  b[2] = (-3 * t * t * t + 3 * t * t + 3 * t + 1) / 6;
  b[3] = t * t * t / 6;
}

// A cubic B-spline control grid over a crop: node n covers position (n - 1) * spacing.
struct Grid {
  double spacing;
  int nx, ny;
  Grid(int rows, int cols, double s)
      : spacing(s), nx(static_cast<int>(cols / s) + 4), ny(static_cast<int>(rows / s) + 4) {}
  int nodes() const { return nx * ny; }
  // Cell of a position and the four basis weights along that axis.
  void locate(double pos, int& cell, double b[4]) const {
    const double t = pos / spacing;
    cell = static_cast<int>(std::floor(t));
    bspline(t - cell, b);
  }
};

// Second differences of the control grid (xx, yy, and xy twice), as rows of a sparse operator;
// R = sum d d^T is the discrete bending energy of one displacement component.
Eigen::SparseMatrix<double> bending_matrix(const Grid& g) {
  std::vector<Eigen::Triplet<double>> rows;
  int row = 0;
  auto id = [&](int a, int b) { return b * g.nx + a; };
  for (int b = 0; b < g.ny; ++b)
    for (int a = 0; a < g.nx; ++a) {
      if (a > 0 && a + 1 < g.nx) {
        rows.emplace_back(row, id(a - 1, b), 1);
        rows.emplace_back(row, id(a, b), -2);
        rows.emplace_back(row++, id(a + 1, b), 1);
      }
      if (b > 0 && b + 1 < g.ny) {
        rows.emplace_back(row, id(a, b - 1), 1);
        rows.emplace_back(row, id(a, b), -2);
        rows.emplace_back(row++, id(a, b + 1), 1);
      }
      if (a + 1 < g.nx && b + 1 < g.ny) {
        const double s = std::sqrt(2.0);
        rows.emplace_back(row, id(a, b), s);
        rows.emplace_back(row, id(a + 1, b), -s);
        rows.emplace_back(row, id(a, b + 1), -s);
        rows.emplace_back(row++, id(a + 1, b + 1), s);
      }
    }
  Eigen::SparseMatrix<double> d(row, g.nodes());
  d.setFromTriplets(rows.begin(), rows.end());
  return Eigen::SparseMatrix<double>(d.transpose() * d);
}

// Adds the B-spline field of control values c (2 per node) to a CV_32FC2 field, separably.
void add_spline_field(const Grid& g, const Eigen::VectorXd& c, cv::Mat& field) {
  std::vector<double> row_x(g.nx), row_y(g.nx);
  std::vector<int> col_cell(field.cols);
  std::vector<double> col_b(4 * field.cols);
  for (int j = 0; j < field.cols; ++j) g.locate(j + 0.5, col_cell[j], &col_b[4 * j]);
  for (int i = 0; i < field.rows; ++i) {
    int cy;
    double by[4];
    g.locate(i + 0.5, cy, by);
    for (int a = 0; a < g.nx; ++a) {
      double sx = 0, sy = 0;
      for (int k = 0; k < 4; ++k) {
        const int n = (cy + k) * g.nx + a;
        sx += by[k] * c[2 * n];
        sy += by[k] * c[2 * n + 1];
      }
      row_x[a] = sx;
      row_y[a] = sy;
    }
    cv::Vec2f* f = field.ptr<cv::Vec2f>(i);
    for (int j = 0; j < field.cols; ++j) {
      const double* bx = &col_b[4 * j];
      double ux = 0, uy = 0;
      for (int k = 0; k < 4; ++k) {
        ux += bx[k] * row_x[col_cell[j] + k];
        uy += bx[k] * row_y[col_cell[j] + k];
      }
      f[j][0] += static_cast<float>(ux);
      f[j][1] += static_cast<float>(uy);
    }
  }
}

struct Sample {
  int channel, row, col;
  float sdf_template;
  double weight;
};

// Gauss-Newton fit of one control grid on top of the field found so far (Cauchy-reweighted). No samples
// where `unseen` (optional CV_32F) is 0.5 or more: there the field follows from the seen ones, through
// the bending prior.
void fit_level(const std::vector<Channel>& channels, const Grid& grid, double sigma, int stride,
               const ResidualParams& params, cv::Mat& field, const cv::Mat& unseen) {
  const int rows = field.rows, cols = field.cols;
  std::vector<Sample> samples;
  for (int ch = 0; ch < static_cast<int>(channels.size()); ++ch) {
    const cv::Mat& st = channels[ch].sdf_template;
    const cv::Mat& where = channels[ch].where;
    for (int i = stride / 2; i < rows; i += stride) {
      const float* s = st.ptr<float>(i);
      const uchar* w = where.empty() ? nullptr : where.ptr<uchar>(i);
      const float* u = unseen.empty() ? nullptr : unseen.ptr<float>(i);
      for (int j = stride / 2; j < cols; j += stride)
        if ((u == nullptr || u[j] < 0.5f) && (w ? w[j] != 0 : std::abs(s[j]) < 3 * sigma))
          samples.push_back({ch, i, j, s[j],
                             channels[ch].weight * stride * stride *
                                 (w ? 1.0 : std::exp(-s[j] * s[j] / (2 * sigma * sigma)))});
    }
  }
  const int n_nodes = grid.nodes(), n_unknowns = 2 * n_nodes;
  const Eigen::SparseMatrix<double> bend = bending_matrix(grid);
  // The prior is weighed against the mean data weight per control point, so that a layer scaled up
  // (with its grid) keeps the same balance between fitting the boundary and staying smooth.
  double total_weight = 0;
  for (const Sample& sm : samples) total_weight += sm.weight;
  const double lambda = params.bending * total_weight / n_nodes;
  Eigen::VectorXd c = Eigen::VectorXd::Zero(n_unknowns);

  // Per node: 2x2 Hessian blocks towards the 7x7 neighbourhood of nodes sharing a sample with it.
  constexpr int kNb = 49;
  std::vector<double> hess(static_cast<size_t>(n_nodes) * kNb * 3);
  Eigen::VectorXd grad(n_unknowns);
  Eigen::SimplicialLDLT<Eigen::SparseMatrix<double>> solver;
  bool analysed = false;
  std::vector<Eigen::Triplet<double>> triplets;

  for (int iter = 0; iter < params.iterations; ++iter) {
    std::fill(hess.begin(), hess.end(), 0.0);
    grad.setZero();
    for (const Sample& sm : samples) {
      const Channel& ch = channels[sm.channel];
      int cx, cy;
      double bx[4], by[4];
      grid.locate(sm.col + 0.5, cx, bx);
      grid.locate(sm.row + 0.5, cy, by);
      double ux = field.at<cv::Vec2f>(sm.row, sm.col)[0], uy = field.at<cv::Vec2f>(sm.row, sm.col)[1];
      for (int kb = 0; kb < 4; ++kb)
        for (int ka = 0; ka < 4; ++ka) {
          const int n = (cy + kb) * grid.nx + cx + ka;
          ux += bx[ka] * by[kb] * c[2 * n];
          uy += bx[ka] * by[kb] * c[2 * n + 1];
        }
      const float px = static_cast<float>(sm.col + ux), py = static_cast<float>(sm.row + uy);
      const double r = sample(ch.sdf_rectified, px, py) - sm.sdf_template;
      const double gx = sample(ch.grad_x, px, py), gy = sample(ch.grad_y, px, py);
      const double w = sm.weight / (1 + (r * r) / (params.robust * params.robust));  // Cauchy (IRLS)
      const double gxx = w * gx * gx, gxy = w * gx * gy, gyy = w * gy * gy;
      for (int kb = 0; kb < 4; ++kb)
        for (int ka = 0; ka < 4; ++ka) {
          const double bk = bx[ka] * by[kb];
          const int n = (cy + kb) * grid.nx + cx + ka;
          grad[2 * n] += w * bk * r * gx;
          grad[2 * n + 1] += w * bk * r * gy;
          double* h = &hess[(static_cast<size_t>(n) * kNb) * 3];
          for (int lb = 0; lb < 4; ++lb)
            for (int la = 0; la < 4; ++la) {
              const double bkl = bk * bx[la] * by[lb];
              double* hb = h + ((lb - kb + 3) * 7 + (la - ka + 3)) * 3;
              hb[0] += bkl * gxx;
              hb[1] += bkl * gxy;
              hb[2] += bkl * gyy;
            }
        }
    }
    triplets.clear();
    for (int n = 0; n < n_nodes; ++n) {
      const int a = n % grid.nx, b = n / grid.nx;
      for (int o = 0; o < kNb; ++o) {
        const double* hb = &hess[(static_cast<size_t>(n) * kNb + o) * 3];
        const int la = a + o % 7 - 3, lb = b + o / 7 - 3;
        if (la < 0 || lb < 0 || la >= grid.nx || lb >= grid.ny) continue;
        const int m = lb * grid.nx + la;
        triplets.emplace_back(2 * n, 2 * m, hb[0]);
        triplets.emplace_back(2 * n, 2 * m + 1, hb[1]);
        triplets.emplace_back(2 * n + 1, 2 * m, hb[1]);
        triplets.emplace_back(2 * n + 1, 2 * m + 1, hb[2]);
      }
    }
    for (int k = 0; k < bend.outerSize(); ++k)
      for (Eigen::SparseMatrix<double>::InnerIterator it(bend, k); it; ++it)
        for (int d = 0; d < 2; ++d)
          triplets.emplace_back(2 * it.row() + d, 2 * it.col() + d, lambda * it.value());
    for (int u = 0; u < n_unknowns; ++u) triplets.emplace_back(u, u, 1e-6);  // keeps nodes without data pinned
    Eigen::SparseMatrix<double> system(n_unknowns, n_unknowns);
    system.setFromTriplets(triplets.begin(), triplets.end());
    Eigen::VectorXd rhs = -grad;
    for (int d = 0; d < 2; ++d) {
      Eigen::VectorXd cd(n_nodes);
      for (int n = 0; n < n_nodes; ++n) cd[n] = c[2 * n + d];
      const Eigen::VectorXd bc = bend * cd;
      for (int n = 0; n < n_nodes; ++n) rhs[2 * n + d] -= lambda * bc[n];
    }
    if (!analysed) {
      solver.analyzePattern(system);
      analysed = true;
    }
    solver.factorize(system);
    if (solver.info() != Eigen::Success) throw std::runtime_error("residual_field: normal equations are singular");
    c += solver.solve(rhs);
  }
  add_spline_field(grid, c, field);
}

}  // namespace

cv::Mat rectify(const cv::Mat& frame_layer, const cv::Mat& map, Interp interp) {
  check_map(map, "map");
  if (frame_layer.empty()) bad("frame_layer", "is empty");
  if (frame_layer.channels() > 4) bad("frame_layer", "expected 1 to 4 channels, got " + size_str(frame_layer));
  cv::Mat dst = cv::Mat::zeros(map.size(), frame_layer.type());
  switch (frame_layer.depth()) {
    case CV_8U: rectify_typed<uint8_t>(frame_layer, map, interp, dst); break;
    case CV_16U: rectify_typed<uint16_t>(frame_layer, map, interp, dst); break;
    case CV_32S: rectify_typed<int32_t>(frame_layer, map, interp, dst); break;
    case CV_32F: rectify_typed<float>(frame_layer, map, interp, dst); break;
    default: bad("frame_layer", "dtype must be uint8, uint16, int32 or float32");
  }
  return dst;
}

cv::Mat identity_map(int rows, int cols, int left, int top) {
  cv::Mat map(rows, cols, CV_32FC2);
  for (int i = 0; i < rows; ++i) {
    cv::Vec2f* m = map.ptr<cv::Vec2f>(i);
    for (int j = 0; j < cols; ++j) m[j] = cv::Vec2f(left + j + 0.5f, top + i + 0.5f);
  }
  return map;
}

cv::Mat residual_field(const cv::Mat& template_mask, const cv::Mat& rectified_mask, const ResidualParams& params,
                       const cv::Mat& template_labels, const cv::Mat& rectified_labels, const cv::Mat& template_luminance,
                       const cv::Mat& rectified_luminance, const cv::Mat& unseen) {
  const cv::Mat t_inside = binary_mask(template_mask, "template_mask");
  const cv::Mat r_inside = binary_mask(rectified_mask, "rectified_mask");
  check_same_size(template_mask, rectified_mask, "template_mask", "rectified_mask");
  if (cv::countNonZero(t_inside) == 0) bad("template_mask", "is empty (no pixel inside the layer)");
  if (cv::countNonZero(r_inside) == 0) bad("rectified_mask", "is empty (no pixel inside the layer)");
  if (template_labels.empty() != rectified_labels.empty())
    bad(template_labels.empty() ? "template_labels" : "rectified_labels",
        "sub-labels must be given for both the template and the rectified layer");
  if (params.cells <= 0 || params.min_spacing < 2 || params.levels < 1 || params.levels > 8 || params.iterations < 1 || params.band <= 0 ||
      params.sample_stride < 1 || params.bending < 0 || params.robust <= 0 || params.field_margin < 0 ||
      !(params.texture_weight >= 0))
    bad("params", "cells > 0, min_spacing >= 2, levels 1..8, iterations >= 1, band > 0, sample_stride >= 1, bending >= 0, "
                  "robust > 0, field_margin >= 0 and texture_weight >= 0 are required");
  if (!unseen.empty() && (unseen.type() != CV_32F || unseen.size() != template_mask.size()))
    bad("unseen", "must be float32 of the template mask's size, got " + size_str(unseen));
  if (template_luminance.empty() != rectified_luminance.empty())
    bad(template_luminance.empty() ? "template_luminance" : "rectified_luminance",
        "luminance must be given for both the template and the rectified layer");
  if (!template_luminance.empty()) {
    check_same_size(template_mask, template_luminance, "template_mask", "template_luminance");
    check_same_size(template_mask, rectified_luminance, "template_mask", "rectified_luminance");
    if (template_luminance.type() != CV_32F || rectified_luminance.type() != CV_32F)
      bad("template_luminance", "luminance must be float32");
  }

  std::vector<Channel> channels;
  channels.push_back(make_channel(t_inside, r_inside, 1.0, coverage(template_mask), coverage(rectified_mask)));
  if (!template_labels.empty()) {
    check_same_size(template_mask, template_labels, "template_mask", "template_labels");
    check_same_size(template_mask, rectified_labels, "template_mask", "rectified_labels");
    const cv::Mat tl = labels_s32(template_labels, "template_labels");
    const cv::Mat rl = labels_s32(rectified_labels, "rectified_labels");
    double max_label;
    cv::minMaxLoc(tl, nullptr, &max_label);
    for (int label = 1; label <= static_cast<int>(max_label); ++label) {
      const cv::Mat t_region = tl == label, r_region = rl == label;
      // A sub-label hidden in this frame (occluded eye) constrains nothing.
      if (cv::countNonZero(t_region) == 0 || cv::countNonZero(r_region) == 0) continue;
      channels.push_back(make_channel(t_region, r_region, params.sublabel_weight));
    }
  }

  const cv::Rect box = cv::boundingRect(t_inside);
  // The geometric mean of the box sides: an elongated part (an arm) gets a grid fine enough across it.
  const double spacing =
      std::max(params.min_spacing, std::sqrt(static_cast<double>(box.width) * box.height) / params.cells);
  cv::Mat field = cv::Mat::zeros(template_mask.size(), CV_32FC2);
  const bool textured = !template_luminance.empty() && params.texture_weight > 0;
  for (int level = params.levels - 1; level >= 0; --level) {
    const double scale = std::ldexp(1.0, level);
    const Grid grid(field.rows, field.cols, spacing * scale);
    // The texture blurred as the band widens: a coarse grid's steps stay within the blur's reach.
    std::vector<Channel> level_channels = channels;
    Channel tex;
    if (textured && texture_channel(template_luminance, rectified_luminance, t_inside, r_inside, 0.5 * params.band * scale,
                                    params.texture_weight, tex))
      level_channels.push_back(std::move(tex));
    fit_level(level_channels, grid, params.band * scale, params.sample_stride * static_cast<int>(scale), params, field, unseen);
  }

  cv::Mat keep;
  const int k = 2 * params.field_margin + 1;
  cv::dilate(t_inside, keep, cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(k, k)));
  cv::Mat out = cv::Mat::zeros(field.size(), CV_32FC2);
  field.copyTo(out, keep);
  return out;
}

cv::Mat compose(const cv::Mat& map, const cv::Mat& field) {
  check_map(map, "map");
  if (field.empty() || field.type() != CV_32FC2) bad("field", "expected an H x W x 2 float32 field, got " + size_str(field));
  check_same_size(map, field, "map", "field");
  const float nan = std::numeric_limits<float>::quiet_NaN();
  cv::Mat out(map.size(), CV_32FC2, cv::Scalar(nan, nan));
  for (int i = 0; i < map.rows; ++i) {
    const cv::Vec2f* f = field.ptr<cv::Vec2f>(i);
    cv::Vec2f* o = out.ptr<cv::Vec2f>(i);
    for (int j = 0; j < map.cols; ++j) {
      const float x = j + f[j][0], y = i + f[j][1];  // array-index coordinates of x + u(x)
      if (!(x > -1 && y > -1 && x < map.cols && y < map.rows)) continue;  // outside (or NaN)
      const float fx0 = std::floor(x), fy0 = std::floor(y);
      const int c0 = static_cast<int>(fx0), r0 = static_cast<int>(fy0);
      const float fx = x - fx0, fy = y - fy0;
      const float wts[4] = {(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy};
      float sx = 0, sy = 0, sw = 0;
      for (int n = 0; n < 4; ++n) {
        const int r = r0 + (n >> 1), c = c0 + (n & 1);
        if (wts[n] == 0 || r < 0 || c < 0 || r >= map.rows || c >= map.cols) continue;
        const cv::Vec2f d = map.at<cv::Vec2f>(r, c);
        if (!(std::isfinite(d[0]) && std::isfinite(d[1]))) continue;
        sx += wts[n] * d[0];
        sy += wts[n] * d[1];
        sw += wts[n];
      }
      // Renormalised over the valid neighbours, so a position at the layer's edge still maps.
      if (sw > 0) o[j] = sw == 1 ? cv::Vec2f(sx, sy) : cv::Vec2f(sx / sw, sy / sw);
    }
  }
  return out;
}

cv::Rect layer_crop(const cv::Mat& template_mask, int margin) {
  const double half = mask_half(template_mask, "template_mask");
  int box[4] = {template_mask.cols, template_mask.rows, -1, -1};
  switch (template_mask.depth()) {
    case CV_8U: grow_box<uint8_t>(template_mask, [](uint8_t a) { return a >= 128; }, box); break;
    case CV_16U: grow_box<uint16_t>(template_mask, [](uint16_t a) { return a >= 32768; }, box); break;
    default: grow_box<float>(template_mask, [&](float a) { return a >= half; }, box); break;
  }
  if (box[2] < 0) return cv::Rect();
  const cv::Rect r(box[0] - margin, box[1] - margin, box[2] - box[0] + 1 + 2 * margin, box[3] - box[1] + 1 + 2 * margin);
  return r & cv::Rect(0, 0, template_mask.cols, template_mask.rows);
}

std::vector<LayerResidual> residual_batch(const std::vector<LayerInput>& layers, const ResidualParams& params,
                                          int crop_margin, const Progress& progress) {
  const int n = static_cast<int>(layers.size());
  std::vector<LayerResidual> results(n);
  std::vector<std::string> errors(n);
  std::atomic<int> done{0};
#pragma omp parallel for schedule(dynamic, 1)
  for (int l = 0; l < n; ++l) {
    if (progress.cancelled()) continue;
    const std::string name = "layers[" + std::to_string(l) + "].";
    try {
      const LayerInput& in = layers[l];
      check_map(in.map, name + "map");
      mask_half(in.template_mask, name + "template_mask");
      const cv::Rect map_rect(in.map_origin, in.map.size());
      if ((map_rect & cv::Rect(0, 0, in.template_mask.cols, in.template_mask.rows)) != map_rect)
        bad(name + "template_mask", "size " + std::to_string(in.template_mask.rows) + " x " +
                                        std::to_string(in.template_mask.cols) + " does not hold the map (" +
                                        std::to_string(in.map.rows) + " x " + std::to_string(in.map.cols) +
                                        " at x " + std::to_string(map_rect.x) + ", y " + std::to_string(map_rect.y) + ")");
      if (in.frame_layer.empty() || (in.frame_layer.channels() != 2 && in.frame_layer.channels() != 4))
        bad(name + "frame_layer", "expected an image with alpha (2 or 4 channels), got " + size_str(in.frame_layer));
      if (!in.template_labels.empty())
        check_same_size(in.template_mask, in.template_labels, name + "template_mask", name + "template_labels");
      if (!in.template_layer.empty()) {
        check_same_size(in.template_mask, in.template_layer, name + "template_mask", name + "template_layer");
        if (in.template_layer.channels() != in.frame_layer.channels() || in.template_layer.depth() != in.frame_layer.depth())
          bad(name + "template_layer", "must have the frame layer's channels and dtype, got " + size_str(in.template_layer));
      }
      if (!in.frame_labels.empty())
        check_same_size(in.frame_layer, in.frame_labels, name + "frame_layer", name + "frame_labels");
      if (!in.frame_hidden.empty()) {
        check_same_size(in.frame_layer, in.frame_hidden, name + "frame_layer", name + "frame_hidden");
        if (in.frame_hidden.type() != CV_8U) bad(name + "frame_hidden", "must be uint8, got " + size_str(in.frame_hidden));
      }
      if (in.template_labels.empty() != in.frame_labels.empty())
        bad(name + (in.template_labels.empty() ? "template_labels" : "frame_labels"),
            "sub-labels must be given for both the template and the frame layer");
      LayerResidual& out = results[l];
      out.crop = layer_crop(in.template_mask, crop_margin);
      if (out.crop.empty()) bad(name + "template_mask", "is empty (no pixel inside the layer)");
      if ((out.crop & map_rect) != out.crop)
        bad(name + "map", "covers template pixels (" + std::to_string(map_rect.x) + ", " + std::to_string(map_rect.y) +
                              ") + " + std::to_string(map_rect.width) + " x " + std::to_string(map_rect.height) +
                              ", which does not hold the layer's crop (" + std::to_string(out.crop.x) + ", " +
                              std::to_string(out.crop.y) + ") + " + std::to_string(out.crop.width) + " x " +
                              std::to_string(out.crop.height));
      const cv::Mat map = in.map(out.crop - in.map_origin);
      const cv::Mat rectified = rectify(in.frame_layer, map, Interp::Linear);
      cv::Mat rectified_alpha;
      cv::extractChannel(rectified, rectified_alpha, rectified.channels() - 1);
      cv::Mat t_labels, r_labels;
      if (!in.template_labels.empty()) {
        t_labels = in.template_labels(out.crop);
        r_labels = rectify(in.frame_labels, map, Interp::Nearest);
      }
      cv::Mat t_lum, r_lum, unseen;
      if (!in.template_layer.empty() && params.texture_weight > 0) {
        t_lum = luminance(in.template_layer(out.crop));
        r_lum = luminance(rectified);
      }
      if (!in.frame_hidden.empty()) {
        // Where layers in front cover the frame layer it is cut, not shaped: those pixels are filled as
        // the template has them (outline and texture), so the cut line is no outline, and nothing is
        // sampled there (a filled pixel would hold the field at no residual): the hidden part follows its
        // seen part's residual.
        cv::Mat h = rectify(in.frame_hidden, map, Interp::Linear), a, t_alpha;
        h.convertTo(h, CV_32F, 1.0 / 255);
        unseen = h;
        // Both masks in units of their own half alpha (uint8 128, uint16 32768, float 0.5).
        const double r_half = mask_half(rectified_alpha, name + "frame_layer"), t_half = mask_half(in.template_mask, name + "template_mask");
        rectified_alpha.convertTo(a, CV_32F, 1.0 / r_half);
        in.template_mask(out.crop).convertTo(t_alpha, CV_32F, 1.0 / t_half);
        cv::Mat filled = a.mul(1 - h) + t_alpha.mul(h);
        filled.convertTo(rectified_alpha, rectified_alpha.depth(), r_half);
        if (!r_lum.empty()) r_lum = r_lum.mul(1 - h) + t_lum.mul(h);
      }
      try {
        out.field = residual_field(in.template_mask(out.crop), rectified_alpha, params, t_labels, r_labels, t_lum, r_lum, unseen);
      } catch (const std::invalid_argument& e) {
        throw std::invalid_argument(name + e.what());
      }
      out.map = compose(map, out.field);
      out.texture = rectify(in.frame_layer, out.map, Interp::Linear);
    } catch (const std::exception& e) {
      errors[l] = e.what();
    }
    ++done;
    if (omp_get_thread_num() == 0) progress.report(static_cast<double>(done) / n);
  }
  progress.throw_if_cancelled();
  for (const std::string& e : errors)
    if (!e.empty()) throw std::invalid_argument(e);
  progress.report(1.0);
  return results;
}

}  // namespace toonsynth::elastic
