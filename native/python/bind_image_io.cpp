#include "bind_common.hpp"
#include "bind_stages.hpp"
#include "toonsynth/image_io.hpp"

namespace toonsynth::bind {

void bind_image_io(py::module_& m) {
  m.def(
      "read_image",
      [](const std::string& path) {
        cv::Mat img;
        {
          py::gil_scoped_release nogil;
          img = read_image(path);
        }
        return array_from_mat(img);
      },
      py::arg("path"),
      "Read an image file as an H x W x C array (uint8, uint16 or float32), channels RGB[A].\n"
      "Raises RuntimeError naming the file when it is missing, unreadable or corrupt.");
  m.def(
      "read_image_info",
      [](const std::string& path) {
        ImageInfo info = read_image_info(path);
        return py::make_tuple(info.width, info.height, info.channels);
      },
      py::arg("path"), "(width, height, channels) of an image file without decoding its pixels.");
  m.def(
      "write_image",
      [](const std::string& path, const py::array& image, int bits) {
        cv::Mat img = mat_from_array(image, "image");
        py::gil_scoped_release nogil;
        write_image(path, img, bits);
      },
      py::arg("path"), py::arg("image"), py::arg("bits") = 0,
      "Write an H x W x C array (uint8/uint16/float32, RGB[A]) as PNG/TIFF (bits 8 or 16) or EXR\n"
      "(bits 16 or 32), atomically: a temporary file is renamed into place.");
}

}  // namespace toonsynth::bind
