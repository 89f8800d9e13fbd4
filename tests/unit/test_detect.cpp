// Detection on synthetic mask maps: window layout, overlap averaging, size fusion,
// components, filtering, boxes and scores, with fake decoders standing in for the network.
#include <catch2/catch.hpp>

#include <cmath>

#include "core/error.hpp"
#include "geometry/detect.hpp"

using namespace nemo;
using namespace nemo::geometry;

namespace {

// Fills [x0, x1) x [y0, y1) of channel ch of an [H, W, 3] image with v.
void fill(Tensor& img, int x0, int y0, int x1, int y1, int ch, float v) {
    const int W = int(img.size(1));
    for (int y = y0; y < y1; ++y)
        for (int x = x0; x < x1; ++x) img.data()[(y * W + x) * 3 + ch] = v;
}

// A "perfect" decoder for images that carry their own ground truth: red = amodal mask
// probability, green = modal mask probability. It samples each crop at S x S (every
// side/S-th pixel, as a resize to S would) and reports those channels.
std::vector<DecodedMaps> render_decoder(const std::vector<Tensor>& crops, int S) {
    std::vector<DecodedMaps> out;
    for (const Tensor& crop : crops) {
        const int side = int(crop.size(0));
        REQUIRE(crop.size(1) == side);
        REQUIRE(crop.size(2) == 3);
        REQUIRE(side % S == 0);
        DecodedMaps m{Tensor({S, S, 3}), Tensor({S, S}), Tensor({S, S}), Tensor({S, S})};
        const int step = side / S;
        for (int r = 0; r < S; ++r)
            for (int c = 0; c < S; ++c) {
                const float* px = crop.data() + ((r * step) * side + c * step) * 3;
                m.mask_full.data()[r * S + c] = px[0];
                m.mask.data()[r * S + c] = px[1];
            }
        out.push_back(m);
    }
    return out;
}

double sum(const Tensor& t) {
    double s = 0;
    for (float v : t.values()) s += v;
    return s;
}

}  // namespace

TEST_CASE("detect: window layout by hand", "[geometry]") {
    // 300 x 480: sides 300 (stride 100) and 150 (stride 50)
    const std::vector<Window> w = window_layout(300, 480, DetectParams{});
    REQUIRE(w.size() == 3 + 8 * 4);  // ceil(180/100)+1 = 3 x 1; ceil(330/50)+1 = 8 x 4
    REQUIRE(w[0].x0 == 0);
    REQUIRE(w[2].x0 == 200);  // reaches 500 > 480: padded
    REQUIRE(w[2].side == 300);
    REQUIRE(w[2].size_index == 0);
    REQUIRE(w[3].side == 150);
    REQUIRE(w[3].size_index == 1);
    REQUIRE(w.back().x0 == 350);
    REQUIRE(w.back().y0 == 150);
    DetectParams p3;
    p3.window_divisors = {3};
    const std::vector<Window> w3 = window_layout(300, 480, p3);  // side 100, stride 33
    REQUIRE(w3.size() == size_t(8 * 13));  // ceil(200/33)+1 = 8 rows, ceil(380/33)+1 = 13
    REQUIRE(w3.back().x0 == 12 * 33);
    REQUIRE(w3.back().y0 == 7 * 33);
}

TEST_CASE("detect: torch nearest indices", "[geometry]") {
    // values from torch.nn.functional.interpolate(mode="nearest") on an arange
    const std::vector<int> i = nearest_source_indices(224, 160);
    const std::vector<int> torch_first{0, 1, 2, 4, 5, 7, 8, 9, 11, 12, 14, 15};
    REQUIRE(std::vector<int>(i.begin(), i.begin() + 12) == torch_first);
    REQUIRE(i.back() == 222);
    // 64 -> 100: torch maps output 50 to input 32 (float rounding), so 50 outputs < 32
    const std::vector<int> j = nearest_source_indices(64, 100);
    REQUIRE(std::count_if(j.begin(), j.end(), [](int v) { return v < 32; }) == 50);
    REQUIRE(nearest_source_indices(7, 7) == std::vector<int>{0, 1, 2, 3, 4, 5, 6});
}

TEST_CASE("detect: crop_square pads with zeros", "[geometry]") {
    Tensor img({4, 5, 3});
    for (int64_t i = 0; i < img.numel(); ++i) img.data()[i] = float(i + 1);
    const Tensor c = crop_square(img, -1, -1, 3);
    REQUIRE(c.shape() == std::vector<int64_t>{3, 3, 3});
    for (int k = 0; k < 3; ++k) {
        REQUIRE(c.data()[k] == 0.0f);                // (0, 0) outside
        REQUIRE(c.data()[(1 * 3 + 0) * 3 + k] == 0.0f);  // (1, 0) outside
        REQUIRE(c.data()[(1 * 3 + 1) * 3 + k] == img.data()[k]);              // image (0, 0)
        REQUIRE(c.data()[(2 * 3 + 2) * 3 + k] == img.data()[(1 * 5 + 1) * 3 + k]);  // (1, 1)
    }
    REQUIRE(sum(crop_square(img, 5, 0, 2)) == 0.0);
    const Tensor br = crop_square(img, 3, 2, 3);  // bottom-right corner, padded
    REQUIRE(br.data()[0] == img.data()[(2 * 5 + 3) * 3]);
    REQUIRE(br.data()[(0 * 3 + 2) * 3] == 0.0f);
    REQUIRE(br.data()[(2 * 3 + 0) * 3] == 0.0f);
}

TEST_CASE("detect: overlapping windows are averaged, threshold is strict", "[geometry]") {
    // 100 x 160, one size: side 100, stride 33, windows at x = 0, 33, 66
    Tensor img({100, 160, 3});
    DetectParams p;
    p.window_divisors = {1};
    p.batch_size = 2;
    p.min_area = 0;
    p.drop_border = false;
    const float amodal_of_window[3] = {0.9f, 0.3f, 0.3f};
    int calls = 0, windows_seen = 0;
    std::vector<std::pair<int, int>> progress;
    auto decode = [&](const std::vector<Tensor>& crops) {
        ++calls;
        std::vector<DecodedMaps> out;
        for (const Tensor& c : crops) {
            REQUIRE(c.size(0) == 100);
            DecodedMaps m{Tensor({64, 64, 3}), Tensor({64, 64}), Tensor({64, 64}),
                          Tensor({64, 64})};
            for (float& v : m.mask_full.values()) v = amodal_of_window[windows_seen];
            for (float& v : m.mask.values()) v = 0.2f;
            ++windows_seen;
            out.push_back(m);
        }
        return out;
    };
    const Detection d =
        detect(img, decode, p, [&](int done, int total) { progress.emplace_back(done, total); });
    REQUIRE(calls == 2);
    REQUIRE(progress == std::vector<std::pair<int, int>>{{2, 3}, {3, 3}});
    auto at = [&](const Tensor& t, int x) { return t.data()[50 * 160 + x]; };
    REQUIRE(at(d.amodal_conf, 10) == Approx(0.9));
    REQUIRE(at(d.amodal_conf, 40) == Approx(0.6));
    REQUIRE(at(d.amodal_conf, 70) == Approx(0.5));
    REQUIRE(at(d.amodal_conf, 110) == Approx(0.3));
    REQUIRE(at(d.amodal_conf, 150) == Approx(0.3));
    REQUIRE(at(d.modal_conf, 70) == Approx(0.2));
    REQUIRE(at(d.amodal_mask, 65) == 1.0f);
    REQUIRE(at(d.amodal_mask, 66) == 0.0f);  // exactly 0.5 is not above the threshold
    REQUIRE(sum(d.modal_mask) == 0.0);
    REQUIRE(d.instances.size() == 1);
    const Instance& inst = d.instances[0];
    REQUIRE(inst.box.x0 == 0);
    REQUIRE(inst.box.y0 == 0);
    REQUIRE(inst.box.x1 == 66);
    REQUIRE(inst.box.y1 == 100);
    REQUIRE(inst.area == 6600);
    REQUIRE(inst.score == Approx((0.9 + 0.6) / 2));

    // the same component touches the border: dropped by default
    windows_seen = 0;
    p.drop_border = true;
    REQUIRE(detect(img, decode, p).instances.empty());
}

TEST_CASE("detect: sizes combine as union of masks and mean of confidences", "[geometry]") {
    // 90 x 90: one window of side 90 says 0.7, the 45-side windows say 0.2 (amodal) and
    // the other way round for the modal mask
    Tensor img({90, 90, 3});
    DetectParams p;
    p.min_area = 0;
    p.drop_border = false;
    auto decode = [](const std::vector<Tensor>& crops) {
        std::vector<DecodedMaps> out;
        for (const Tensor& c : crops) {
            const bool big = c.size(0) == 90;
            DecodedMaps m{Tensor({16, 16, 3}), Tensor({16, 16}), Tensor({16, 16}),
                          Tensor({16, 16})};
            for (float& v : m.mask_full.values()) v = big ? 0.7f : 0.2f;
            for (float& v : m.mask.values()) v = big ? 0.2f : 0.7f;
            out.push_back(m);
        }
        return out;
    };
    const Detection d = detect(img, decode, p);
    REQUIRE(sum(d.amodal_mask) == 90 * 90);
    REQUIRE(sum(d.modal_mask) == 90 * 90);
    for (int i : {0, 4049, 8099}) {
        REQUIRE(d.amodal_conf.data()[i] == Approx(0.45));
        REQUIRE(d.modal_conf.data()[i] == Approx(0.45));
    }
    REQUIRE(d.instances.size() == 1);
    REQUIRE(d.instances[0].score == Approx(0.45));
}

TEST_CASE("detect: two instances found, border-touching and small ones dropped", "[geometry]") {
    const int H = 300, W = 480;
    Tensor img({H, W, 3});
    fill(img, 60, 40, 180, 140, 0, 0.9f);    // A: amodal
    fill(img, 60, 40, 120, 140, 1, 1.0f);    //    modal: left half
    fill(img, 260, 150, 400, 260, 0, 0.8f);  // B: amodal
    fill(img, 260, 150, 400, 260, 1, 1.0f);  //    modal: all
    fill(img, 420, 100, 480, 200, 0, 0.9f);  // C: touches the right border
    fill(img, 220, 20, 240, 40, 0, 0.9f);    // D: 400 pixels < min_area 1024
    std::vector<std::pair<int, int>> progress;
    const Detection d = detect(
        img, [](const std::vector<Tensor>& crops) { return render_decoder(crops, 150); },
        DetectParams{}, [&](int done, int total) { progress.emplace_back(done, total); });

    REQUIRE(progress.size() == 5);  // 35 windows in batches of 8
    REQUIRE(progress.back() == std::pair<int, int>{35, 35});
    REQUIRE(d.amodal_mask.shape() == std::vector<int64_t>{H, W});
    // union of the two sizes covers all four rectangles exactly
    REQUIRE(sum(d.amodal_mask) == 12000 + 15400 + 6000 + 400);

    REQUIRE(d.instances.size() == 2);
    const Instance& a = d.instances[0];  // higher score first
    REQUIRE(a.box.x0 == 60);
    REQUIRE(a.box.y0 == 40);
    REQUIRE(a.box.x1 == 180);
    REQUIRE(a.box.y1 == 140);
    REQUIRE(a.area == 12000);
    REQUIRE(a.score == Approx(0.9).epsilon(1e-6));
    REQUIRE(sum(a.amodal) == 12000);
    REQUIRE(sum(a.modal) == 6000);
    const Instance& b = d.instances[1];
    REQUIRE(b.box.x0 == 260);
    REQUIRE(b.box.y0 == 150);
    REQUIRE(b.box.x1 == 400);
    REQUIRE(b.box.y1 == 260);
    REQUIRE(b.area == 15400);
    REQUIRE(b.score == Approx(0.8).epsilon(1e-6));
    REQUIRE(sum(b.modal) == 15400);

    // keep the small one and the border one when asked
    DetectParams keep;
    keep.min_area = 0;
    keep.drop_border = false;
    const Detection all = detect(
        img, [](const std::vector<Tensor>& crops) { return render_decoder(crops, 150); }, keep);
    REQUIRE(all.instances.size() == 4);
}

TEST_CASE("detect: decoder contract violations are errors", "[geometry]") {
    Tensor img({60, 60, 3});
    DetectParams p;
    REQUIRE_THROWS_WITH(detect(img, [](const std::vector<Tensor>&) {
                            return std::vector<DecodedMaps>{};
                        }, p),
                        Catch::Contains("results for"));
    REQUIRE_THROWS_WITH(detect(img, [](const std::vector<Tensor>& crops) {
                            std::vector<DecodedMaps> out(crops.size());
                            for (auto& m : out) {
                                m.mask = Tensor({8, 8});
                                m.mask_full = Tensor({8, 8});
                                m.mask_full.data()[3] = NAN;
                            }
                            return out;
                        }, p),
                        Catch::Contains("non-finite mask_full"));
    REQUIRE_THROWS_WITH(detect(Tensor({60, 60}), nullptr, p), Catch::Contains("[H, W, 3]"));
}

TEST_CASE("detect: square box around a detection", "[geometry]") {
    auto same = [](const Box& a, const Box& b) {
        return a.x0 == b.x0 && a.y0 == b.y0 && a.x1 == b.x1 && a.y1 == b.y1;
    };
    REQUIRE(same(square_box_around({100, 50, 160, 90}, 640, 480), {100, 40, 160, 100}));
    // centre at x = 30, side 61: corner floor(-0.5) = -1, shifted inside to 0
    REQUIRE(same(square_box_around({10, 10, 50, 71}, 640, 480), {0, 10, 61, 71}));
    REQUIRE(same(square_box_around({610, 400, 640, 470}, 640, 480), {570, 400, 640, 470}));
    // taller than the image: stays centred vertically
    REQUIRE(same(square_box_around({0, 0, 100, 80}, 100, 80), {0, -10, 100, 90}));
}

TEST_CASE("detect: pose per instance decodes the square crops", "[geometry]") {
    Tensor img({120, 200, 3});
    Instance a, b;
    a.box = {10, 20, 50, 40};  // -> square side 40 at (10, 10)
    b.box = {100, 30, 130, 90};  // -> side 60
    std::vector<int> sides;
    auto decode = [&](const std::vector<Tensor>& crops) {
        std::vector<DecodedMaps> out;
        for (const Tensor& c : crops) {
            sides.push_back(int(c.size(0)));
            out.push_back({Tensor({32, 32, 3}), Tensor({32, 32}), Tensor({32, 32}),
                           Tensor({32, 32})});
        }
        return out;
    };
    const std::vector<PoseResult> poses =
        instance_poses(img, {a, b}, decode, {300, 300, 100, 60}, PoseParams{}, 1);
    REQUIRE(sides == std::vector<int>{40, 60});
    REQUIRE(poses.size() == 2);
    for (const PoseResult& r : poses) REQUIRE(r.reason == "too few confident points (0 < 256)");
}
