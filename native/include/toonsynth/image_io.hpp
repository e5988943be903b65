// Image files through OpenImageIO: PNG (8/16-bit), EXR, TIFF, JPEG in; PNG, EXR, TIFF out.
#pragma once

#include <opencv2/core.hpp>
#include <string>

namespace toonsynth {

// Reads an image as H x W x C (C = 1..4) in its own depth: CV_8U, CV_16U or CV_32F.
// Channels are in file order (RGB[A]), not OpenCV's BGR; alpha is straight (not premultiplied). Throws std::runtime_error naming the file.
cv::Mat read_image(const std::string& path);

// Size and channel count without decoding the pixels.
struct ImageInfo {
  int width = 0, height = 0, channels = 0;
};
ImageInfo read_image_info(const std::string& path);

// Writes an H x W x C image (CV_8U, CV_16U or CV_32F; RGB[A] order). The format comes from the
// extension. `bits` selects the file depth: 8 or 16 for PNG/TIFF, 16 (half) or 32 for EXR,
// 0 = keep the image's own depth where the format allows it. Floats are clamped to [0,1] for
// integer formats. The file is written to a temporary name beside `path` and renamed, so an
// interrupted write never leaves a truncated file under the final name.
void write_image(const std::string& path, const cv::Mat& image, int bits = 0);

}  // namespace toonsynth
