// toonsynth-synth: guided appearance synthesis from the command line, with EbSynth's arguments and
// defaults so EbSynth scripts run unchanged, plus -mask, -seed and -threads.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <opencv2/core.hpp>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <png.h>
#include <unistd.h>

#include <cstring>

#include "toonsynth/synthesis.hpp"

using namespace toonsynth;

namespace {

const char* kUsage =
    "usage: toonsynth-synth -style STYLE.png -guide SOURCE.png TARGET.png [-weight W] [-guide ...] [options]\n"
    "  -style FILE            the exemplar's style (-weight after it: style weight, default 1)\n"
    "  -guide SOURCE TARGET   a guide pair (-weight after it: its weight, default 1/number of guides)\n"
    "  -output FILE           output image (default output.png)\n"
    "  -uniformity W          uniformity weight (default 3500)\n"
    "  -patchsize N           odd patch size >= 3 (default 5)\n"
    "  -pyramidlevels N       pyramid levels (default: as many as fit)\n"
    "  -searchvoteiters N     search/vote rounds per level (default 6)\n"
    "  -patchmatchiters N     PatchMatch passes per search (default 4)\n"
    "  -stopthreshold N       pixels that moved less than N (8-bit units) rest (default 5; 0 = never)\n"
    "  -extrapass3x3          finish with a 3x3-patch round at full resolution\n"
    "  -mask FILE             target foreground mask: only it is synthesised, the output gets it as alpha\n"
    "  -seed N                random seed (default 0); same seed, same output, whatever -threads\n"
    "  -threads N             worker threads (default 0 = all cores)\n";

struct Fail : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// EbSynth's channel rules: an alpha channel that is opaque everywhere is dropped, and an image whose
// colour channels are all equal counts as one grey channel (the cost is the same, the search faster).
cv::Mat simplify(const cv::Mat& img) {
  std::vector<cv::Mat> ch;
  cv::split(img, ch);
  if (ch.size() == 2 || ch.size() == 4) {
    double lo, hi;
    cv::minMaxLoc(ch.back(), &lo, &hi);
    const double opaque = img.depth() == CV_8U ? 255 : img.depth() == CV_16U ? 65535 : 1.0;
    if (lo >= opaque) ch.pop_back();
  }
  if (ch.size() == 3 && cv::countNonZero(ch[0] != ch[1]) == 0 && cv::countNonZero(ch[0] != ch[2]) == 0) ch.resize(1);
  cv::Mat out;
  cv::merge(ch, out);
  return out;
}

// Gives a guide pair the same channel count: grey is repeated as RGB, RGB gets an opaque alpha.
void match_channels(cv::Mat& a, cv::Mat& b, const std::string& what) {
  auto widen = [](cv::Mat& m, int c) {
    std::vector<cv::Mat> ch;
    cv::split(m, ch);
    if (ch.size() == 1 && c >= 3) ch = {ch[0], ch[0], ch[0]};
    if (ch.size() == 3 && c == 4) {
      const double opaque = m.depth() == CV_8U ? 255 : m.depth() == CV_16U ? 65535 : 1.0;
      ch.push_back(cv::Mat(m.size(), ch[0].type(), cv::Scalar(opaque)));
    }
    cv::merge(ch, m);
  };
  if (a.channels() < b.channels()) widen(a, b.channels());
  if (b.channels() < a.channels()) widen(b, a.channels());
  if (a.channels() != b.channels())
    throw Fail(what + ": " + std::to_string(a.channels()) + " and " + std::to_string(b.channels()) +
               " channels cannot be matched");
}

// PNG through libpng's simplified API rather than OpenImageIO: OpenImageIO's 260 shared libraries cost
// ~0.7 s of CPU at every start, more than a whole small synthesis. 16-bit files are read as 8-bit.
cv::Mat read_png(const std::string& path) {
  png_image img;
  std::memset(&img, 0, sizeof img);
  img.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_file(&img, path.c_str()))
    throw Fail("cannot read '" + path + "': " + img.message + " (toonsynth-synth reads PNG files)");
  img.format &= PNG_FORMAT_FLAG_ALPHA | PNG_FORMAT_FLAG_COLOR;  // 8-bit, no colour map, RGB order
  const int channels = PNG_IMAGE_SAMPLE_CHANNELS(img.format);
  cv::Mat m(static_cast<int>(img.height), static_cast<int>(img.width), CV_8UC(channels));
  if (!png_image_finish_read(&img, nullptr, m.data, static_cast<png_int_32>(m.step), nullptr))
    throw Fail("cannot read '" + path + "': " + img.message);
  return m;
}

// Written beside the final name and renamed, so an interrupted run never leaves a truncated file.
void write_png(const std::string& path, const cv::Mat& m) {
  png_image img;
  std::memset(&img, 0, sizeof img);
  img.version = PNG_IMAGE_VERSION;
  img.width = m.cols;
  img.height = m.rows;
  const int formats[] = {PNG_FORMAT_GRAY, PNG_FORMAT_GA, PNG_FORMAT_RGB, PNG_FORMAT_RGBA};
  img.format = formats[m.channels() - 1];
  const std::string tmp = path + ".tmp";
  if (!png_image_write_to_file(&img, tmp.c_str(), 0, m.data, static_cast<png_int_32>(m.step), nullptr) ||
      std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw Fail("cannot write '" + path + "'");
  }
}

cv::Mat load(const std::string& path) { return simplify(read_png(path)); }

struct GuideArg {
  std::string source, target;
  float weight = NAN;
};

// The whole of v as an int or a float; anything else (trailing text, out of range) fails naming the option.
template <class Number>
Number parse_number(const std::string& opt, const std::string& v) {
  constexpr bool integer = std::is_integral_v<Number>;
  try {
    size_t pos = 0;
    Number n;
    if constexpr (integer) n = std::stoi(v, &pos); else n = std::stof(v, &pos);
    if (pos == v.size()) return n;
  } catch (...) {
  }
  throw Fail("bad " + opt + " argument '" + v + "' (expected " + (integer ? "an integer" : "a number") + ")");
}

int parse_int(const std::string& opt, const std::string& v) { return parse_number<int>(opt, v); }
float parse_float(const std::string& opt, const std::string& v) { return parse_number<float>(opt, v); }

int run(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  std::string style_path, output = "output.png", mask_path;
  float style_weight = NAN;
  enum class Weighs { nothing, style, guide } weighs = Weighs::nothing;  // what a -weight applies to
  std::vector<GuideArg> guides;
  SynthesisParams p;
  // EbSynth's options that each set one integer field of the parameters.
  const std::pair<std::string, int*> int_options[] = {
      {"-patchsize", &p.patch_size},          {"-pyramidlevels", &p.pyramid_levels},
      {"-searchvoteiters", &p.search_vote_iters}, {"-patchmatchiters", &p.patchmatch_iters},
      {"-stopthreshold", &p.stop_threshold},  {"-threads", &p.threads}};
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&](int k = 1) -> const std::string& {
      if (i + k >= args.size()) throw Fail("missing argument for the " + a + " option");
      i += k;
      return args[i - k + 1];
    };
    const auto int_option = std::find_if(std::begin(int_options), std::end(int_options),
                                         [&](const auto& o) { return o.first == a; });
    if (int_option != std::end(int_options)) {
      *int_option->second = parse_int(a, value());
      if (a == "-pyramidlevels" && p.pyramid_levels < 1) throw Fail("bad -pyramidlevels argument (expected >= 1)");
    } else if (a == "-style") {
      style_path = value();
      weighs = Weighs::style;
    } else if (a == "-guide") {
      const std::string& src = value(2);
      guides.push_back({src, args[i], NAN});
      weighs = Weighs::guide;
    } else if (a == "-weight") {
      const float w = parse_float(a, value());
      if (weighs == Weighs::style) style_weight = w;
      else if (weighs == Weighs::guide) guides.back().weight = w;
      else throw Fail("-weight must follow a -style or -guide option");
    } else if (a == "-output") {
      output = value();
    } else if (a == "-mask") {
      mask_path = value();
    } else if (a == "-uniformity") {
      p.uniformity = parse_float(a, value());
    } else if (a == "-extrapass3x3") {
      p.extra_pass_3x3 = true;
    } else if (a == "-seed") {
      p.seed = static_cast<uint64_t>(parse_int(a, value()));
    } else if (a == "-h" || a == "-help" || a == "--help") {
      std::fputs(kUsage, stdout);
      return 0;
    } else {
      throw Fail("unrecognized option '" + a + "' (see toonsynth-synth -help)");
    }
  }
  if (style_path.empty()) throw Fail("no -style given");
  if (guides.empty()) throw Fail("no -guide given: at least one guide pair is required");

  SynthesisExemplar ex;
  ex.style = load(style_path);
  std::vector<cv::Mat> target_guides;
  for (const GuideArg& g : guides) {
    cv::Mat s = load(g.source), t = load(g.target);
    match_channels(s, t, "-guide " + g.source + " " + g.target);
    if (s.size() != ex.style.size())
      throw Fail("source guide '" + g.source + "' is " + std::to_string(s.cols) + "x" + std::to_string(s.rows) +
                 ", the style '" + style_path + "' " + std::to_string(ex.style.cols) + "x" + std::to_string(ex.style.rows));
    if (!target_guides.empty() && t.size() != target_guides[0].size())
      throw Fail("target guide '" + g.target + "' does not match the size of '" + guides[0].target + "'");
    ex.guides.push_back(s);
    target_guides.push_back(t);
    p.guide_weights.push_back(std::isnan(g.weight) ? 1.0f / guides.size() : g.weight);
  }
  p.style_weight = std::isnan(style_weight) ? 1.0f : style_weight;
  cv::Mat mask;
  if (!mask_path.empty()) {
    mask = read_png(mask_path);
    if (mask.size() != target_guides[0].size())
      throw Fail("mask '" + mask_path + "' is " + std::to_string(mask.cols) + "x" + std::to_string(mask.rows) +
                 ", the target guides " + std::to_string(target_guides[0].cols) + "x" +
                 std::to_string(target_guides[0].rows));
  }

  const auto t0 = std::chrono::steady_clock::now();
  const SynthesisResult res = synthesize({ex}, target_guides, mask, p);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  write_png(output, res.image);
  std::printf("toonsynth-synth: wrote %s (%dx%d, %d channels) in %.3f s\n", output.c_str(), res.image.cols,
              res.image.rows, res.image.channels(), secs);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  // OpenMP threads that spin while waiting at barriers burn the CPU other processes need; on a busy
  // machine (a farm, several frames at once) that made 2 threads slower than 1. libgomp reads the policy
  // once at load, so set it and start again (unless the caller chose one).
  if (!std::getenv("OMP_WAIT_POLICY")) {
    setenv("OMP_WAIT_POLICY", "PASSIVE", 1);
    execv("/proc/self/exe", argv);  // returns only on failure: then run as we are
  }
  if (argc < 2) {
    std::fputs(kUsage, stderr);
    return 1;
  }
  try {
    return run(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "toonsynth-synth: error: %s\n", e.what());
    return 1;
  }
}
