#include <gtest/gtest.h>

#include <sys/resource.h>

#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include "toonsynth/image_io.hpp"

using namespace toonsynth;
namespace fs = std::filesystem;

namespace {
fs::path temp_dir() {
  fs::path d = fs::temp_directory_path() / ("toonsynth_io_" + std::to_string(::getpid()));
  fs::create_directories(d);
  return d;
}
cv::Mat gradient(int h, int w, int c, int depth) {
  cv::Mat m(h, w, CV_MAKETYPE(depth, c));
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      for (int k = 0; k < c; ++k) {
        double v = (x * 7 + y * 13 + k * 29) % 256 / 255.0;
        if (depth == CV_8U) m.ptr<uint8_t>(y)[x * c + k] = static_cast<uint8_t>(v * 255);
        if (depth == CV_16U) m.ptr<uint16_t>(y)[x * c + k] = static_cast<uint16_t>(v * 65535);
        if (depth == CV_32F) m.ptr<float>(y)[x * c + k] = static_cast<float>(v);
      }
  return m;
}
}  // namespace

TEST(ImageIO, PngRoundTripIsExact8And16Bit) {
  auto dir = temp_dir();
  for (int depth : {CV_8U, CV_16U}) {
    cv::Mat img = gradient(17, 23, 4, depth);
    auto path = (dir / "a.png").string();
    write_image(path, img);
    cv::Mat back = read_image(path);
    ASSERT_EQ(back.type(), img.type());
    EXPECT_EQ(cv::norm(back, img, cv::NORM_INF), 0.0);
  }
  fs::remove_all(dir);
}

TEST(ImageIO, ExrFloatRoundTrip) {
  auto dir = temp_dir();
  cv::Mat img = gradient(9, 11, 3, CV_32F);
  auto path = (dir / "a.exr").string();
  write_image(path, img, 32);
  cv::Mat back = read_image(path);
  ASSERT_EQ(back.type(), CV_32FC3);
  EXPECT_LT(cv::norm(back, img, cv::NORM_INF), 1e-7);
  fs::remove_all(dir);
}

TEST(ImageIO, FloatToPngIsClampedAndQuantised) {
  auto dir = temp_dir();
  cv::Mat img(2, 2, CV_32FC1, cv::Scalar(2.0f));
  img.at<float>(0, 0) = -1.0f;
  img.at<float>(1, 1) = 0.5f;
  auto path = (dir / "c.png").string();
  write_image(path, img, 8);
  cv::Mat back = read_image(path);
  EXPECT_EQ(back.at<uint8_t>(0, 0), 0);
  EXPECT_EQ(back.at<uint8_t>(0, 1), 255);
  EXPECT_EQ(back.at<uint8_t>(1, 1), 128);
  fs::remove_all(dir);
}

TEST(ImageIO, CorruptAndMissingFilesNameThePath) {
  auto dir = temp_dir();
  auto path = (dir / "broken.png").string();
  write_image(path, gradient(32, 32, 3, CV_8U));
  fs::resize_file(path, fs::file_size(path) / 2);  // truncated PNG
  try {
    read_image(path);
    FAIL() << "truncated PNG was read";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("broken.png"), std::string::npos);
  }
  EXPECT_THROW(read_image((dir / "missing.png").string()), std::runtime_error);
  fs::remove_all(dir);
}

TEST(ImageIO, FailedWriteLeavesNoFile) {
  auto dir = temp_dir();
  EXPECT_THROW(write_image((dir / "x.bmp2").string(), gradient(4, 4, 3, CV_8U)), std::invalid_argument);
  EXPECT_THROW(write_image((dir / "no_such_dir" / "x.png").string(), gradient(4, 4, 3, CV_8U)), std::runtime_error);
  EXPECT_TRUE(fs::is_empty(dir));
  fs::remove_all(dir);
}

TEST(ImageIO, AWriteTheDiskRefusesPartWayLeavesNoFile) {
  // RLIMIT_FSIZE makes the kernel refuse writes past a size, as a full disk does; PNG encoders do not
  // all report that, so write_image must find the truncated file itself and keep it off the final name.
  auto dir = temp_dir();
  cv::Mat noise(128, 128, CV_8UC4);
  cv::randu(noise, 0, 256);  // incompressible: the PNG is ~64 KiB
  rlimit saved{};
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &saved), 0);
  auto previous = std::signal(SIGXFSZ, SIG_IGN);
  rlimit small = saved;
  small.rlim_cur = 4096;
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &small), 0);
  const std::string path = (dir / "0003.png").string();
  std::string message;
  try {
    write_image(path, noise);
  } catch (const std::runtime_error& e) {
    message = e.what();
  }
  setrlimit(RLIMIT_FSIZE, &saved);
  std::signal(SIGXFSZ, previous);
  EXPECT_NE(message.find("0003.png"), std::string::npos) << message;
  EXPECT_TRUE(fs::is_empty(dir));  // neither the frame nor its temporary
  write_image(path, noise);          // with room again the same call succeeds
  EXPECT_EQ(cv::norm(read_image(path), noise, cv::NORM_INF), 0);
  fs::remove_all(dir);
}
