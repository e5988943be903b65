#include "toonsynth/image_io.hpp"

#include <OpenImageIO/imageio.h>
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <stdexcept>

namespace toonsynth {
namespace {

std::string lower_extension(const std::string& path) {
  auto dot = path.find_last_of('.');
  if (dot == std::string::npos) return "";
  std::string ext = path.substr(dot + 1);
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext;
}

int cv_depth_for(const OIIO::TypeDesc& t) {
  if (t == OIIO::TypeDesc::UINT8) return CV_8U;
  if (t == OIIO::TypeDesc::UINT16) return CV_16U;
  return CV_32F;
}

OIIO::TypeDesc oiio_type_for(int depth) {
  switch (depth) {
    case CV_8U: return OIIO::TypeDesc::UINT8;
    case CV_16U: return OIIO::TypeDesc::UINT16;
    case CV_32F: return OIIO::TypeDesc::FLOAT;
  }
  throw std::invalid_argument("write_image: image depth must be uint8, uint16 or float32");
}

}  // namespace

ImageInfo read_image_info(const std::string& path) {
  auto in = OIIO::ImageInput::open(path);
  if (!in) throw std::runtime_error(path + ": cannot read image (" + OIIO::geterror() + ")");
  const OIIO::ImageSpec& spec = in->spec();
  ImageInfo info{spec.width, spec.height, spec.nchannels};
  in->close();
  return info;
}

cv::Mat read_image(const std::string& path) {
  // Keep straight (unassociated) alpha as stored in PNG/TIFF: OIIO would premultiply otherwise.
  OIIO::ImageSpec config;
  config.attribute("oiio:UnassociatedAlpha", 1);
  auto in = OIIO::ImageInput::open(path, &config);
  if (!in) throw std::runtime_error(path + ": cannot read image (" + OIIO::geterror() + ")");
  const OIIO::ImageSpec spec = in->spec();
  if (spec.nchannels < 1 || spec.nchannels > 4)
    throw std::runtime_error(path + ": " + std::to_string(spec.nchannels) + " channels, expected 1 to 4");
  const int depth = cv_depth_for(spec.format);
  cv::Mat image(spec.height, spec.width, CV_MAKETYPE(depth, spec.nchannels));
  const OIIO::TypeDesc type = depth == CV_8U ? OIIO::TypeDesc::UINT8
                              : depth == CV_16U ? OIIO::TypeDesc::UINT16 : OIIO::TypeDesc::FLOAT;
  if (!in->read_image(0, 0, 0, spec.nchannels, type, image.data)) {
    std::string err = in->geterror();
    throw std::runtime_error(path + ": corrupt or truncated image (" + err + ")");
  }
  in->close();
  return image;
}

void write_image(const std::string& path, const cv::Mat& image, int bits) {
  if (image.empty()) throw std::invalid_argument(path + ": refusing to write an empty image");
  if (image.channels() < 1 || image.channels() > 4)
    throw std::invalid_argument(path + ": image must have 1 to 4 channels");
  const std::string ext = lower_extension(path);
  OIIO::TypeDesc file_type;
  if (ext == "png" || ext == "tif" || ext == "tiff") {
    int b = bits ? bits : (image.depth() == CV_8U ? 8 : 16);
    if (b != 8 && b != 16) throw std::invalid_argument(path + ": PNG/TIFF bits must be 8 or 16");
    file_type = b == 8 ? OIIO::TypeDesc::UINT8 : OIIO::TypeDesc::UINT16;
  } else if (ext == "exr") {
    int b = bits ? bits : 16;
    if (b != 16 && b != 32) throw std::invalid_argument(path + ": EXR bits must be 16 or 32");
    file_type = b == 16 ? OIIO::TypeDesc::HALF : OIIO::TypeDesc::FLOAT;
  } else if (ext == "jpg" || ext == "jpeg") {
    file_type = OIIO::TypeDesc::UINT8;
  } else {
    throw std::invalid_argument(path + ": unsupported output format '." + ext + "' (use png, exr or tif)");
  }

  // Integer files from float pixels: clamp to [0,1] first (OIIO would wrap otherwise on some paths).
  cv::Mat pixels = image.isContinuous() ? image : image.clone();
  if (pixels.depth() == CV_32F && file_type != OIIO::TypeDesc::HALF && file_type != OIIO::TypeDesc::FLOAT) {
    cv::Mat clamped;
    cv::min(cv::max(pixels, 0.0), 1.0, clamped);
    pixels = clamped;
  }

  // A unique temporary beside the final file (threads and processes may write neighbours at once),
  // named <file>.tmp<host>-<pid>-<random>.<ext> as the Python writers name theirs: a render-farm chunk
  // clearing a gone writer's leftovers then knows a live writer's (or another host's) file by its name.
  char host_buf[256] = {0};
  std::string host = ::gethostname(host_buf, sizeof host_buf - 1) == 0 ? host_buf : "";
  host = host.substr(0, host.find('.'));
  std::replace(host.begin(), host.end(), '-', '_');
  if (host.empty()) host = "host";
  std::string tmp = path + ".tmp" + host + "-" + std::to_string(::getpid()) + "-XXXXXX." + ext;
  const int fd = ::mkstemps(tmp.data(), static_cast<int>(ext.size()) + 1);
  if (fd < 0) throw std::runtime_error(path + ": cannot write (" + std::strerror(errno) + ")");
  ::close(fd);
  auto fail = [&](const std::string& why) {
    std::remove(tmp.c_str());
    throw std::runtime_error(path + ": write failed (" + why + ")");
  };
  OIIO::ImageSpec spec(pixels.cols, pixels.rows, pixels.channels(), file_type);
  if (pixels.channels() == 4) spec.alpha_channel = 3;
  spec.attribute("oiio:UnassociatedAlpha", 1);  // pixels are straight alpha: store them as they are
  if (ext == "exr") spec.attribute("compression", "zip");
  auto out = OIIO::ImageOutput::create(tmp);
  if (!out || !out->open(tmp, spec)) fail(out ? out->geterror() : OIIO::geterror());
  bool ok = out->write_image(oiio_type_for(pixels.depth()), pixels.data);
  std::string err = out->geterror();
  ok = out->close() && ok;
  if (!ok) fail(err);
  // The encoders do not all report a failed write (a full disk left truncated PNGs behind): flush the
  // file to the disk, then decode it whole before it may take the final name.
  const int rfd = ::open(tmp.c_str(), O_RDONLY);
  if (rfd < 0 || ::fsync(rfd) != 0) {
    const std::string why = std::strerror(errno);
    if (rfd >= 0) ::close(rfd);
    fail(why);
  }
  ::close(rfd);
  cv::Mat back;
  try {
    back = read_image(tmp);
  } catch (const std::runtime_error&) {
    fail("the written file does not decode: disk full or I/O error?");
  }
  if (back.cols != pixels.cols || back.rows != pixels.rows || back.channels() != pixels.channels())
    fail("the written file reads back as " + std::to_string(back.cols) + "x" + std::to_string(back.rows) + "x" +
         std::to_string(back.channels()));
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    throw std::runtime_error(path + ": cannot rename temporary file into place");
  }
}

}  // namespace toonsynth
