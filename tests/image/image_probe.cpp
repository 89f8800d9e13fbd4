// The 8-bit pixels the library makes of image files, for tests/image/test_pillow_path.py to
// compare with Pillow's. Reads jobs from stdin, one per line, and writes each result's
// raw RGB bytes (row-major, width * height * 3) to OUT:
//   decode IN OUT              load_image
//   resize IN OUT W H          resize_pil of the decoded image
//   file IN OUT S              file_input
//   frame IN OUT S             frame_input
//   box IN OUT X0 Y0 SIDE S    box_input
// Paths hold no spaces. Exits non-zero naming the first job that fails.
#include <cstdio>
#include <exception>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>

#include "core/image.hpp"
#include "nets/preprocess.hpp"

int main() {
    std::string line, last;
    nemo::RgbImage image;  // of `last`: consecutive jobs on one file decode it once
    while (std::getline(std::cin, line)) {
        std::istringstream job(line);
        std::string op, in, out;
        job >> op >> in >> out;
        try {
            if (in != last) {
                last.clear();
                image = nemo::load_image(in);
                last = in;
            }
            nemo::RgbImage r;
            int64_t a = 0, b = 0, c = 0, s = 0;
            if (op == "decode") {
                r = image;
            } else if (op == "resize" && job >> a >> b) {
                r = nemo::resize_pil(image, a, b);
            } else if (op == "file" && job >> s) {
                r = nemo::file_input(image, s);
            } else if (op == "frame" && job >> s) {
                r = nemo::frame_input(image, s);
            } else if (op == "box" && job >> a >> b >> c >> s) {
                r = nemo::box_input(image, a, b, c, s);
            } else {
                std::cerr << "image_probe: bad job: " << line << "\n";
                return 2;
            }
            std::ofstream f(out, std::ios::binary);
            f.write(reinterpret_cast<const char*>(r.pixels.data()), std::streamsize(r.pixels.size()));
            if (!f) throw std::runtime_error("cannot write " + out);
        } catch (const std::exception& e) {
            std::cerr << "image_probe: " << line << ": " << e.what() << "\n";
            return 1;
        }
    }
    return 0;
}
