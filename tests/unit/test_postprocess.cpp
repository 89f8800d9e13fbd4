// Postprocess of the head's raw map (reference-model.md 7.4) in every depth and
// confidence mode against the formulas written out in double; the linear head's
// pixel shuffle against a naive one.
#include <catch2/catch.hpp>

#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "nets/dpt.hpp"
#include "weights/safetensors.hpp"

using nemo::Tensor;
using nemo::weights::OutputMode;

namespace {

const double kInf = std::numeric_limits<double>::infinity();

// [2, 3, 5, c] with random logits in [-4, 4], plus a zero pixel and large logits.
Tensor make_raw(int64_t c, std::mt19937& rng) {
    Tensor t({2, 3, 5, c});
    std::uniform_real_distribution<float> u(-4.0f, 4.0f);
    for (float& v : t.values()) v = u(rng);
    for (int64_t k = 0; k < c; ++k) t.data()[k] = 0.0f;         // pixel 0: all zero
    for (int64_t k = 0; k < c; ++k) t.data()[c + k] = 25.0f;    // pixel 1: past softplus' 20
    for (int64_t k = 0; k < c; ++k) t.data()[2 * c + k] = -30.0f;
    return t;
}

void expect_close(float got, double want, const std::string& what) {
    INFO(what << ": got " << got << ", want " << want);
    CHECK(std::abs(double(got) - want) <= 2e-6 * std::max(1.0, std::abs(want)));
}

double sigmoid(double x) { return 1.0 / (1.0 + std::exp(-x)); }

// Reference-model.md 7.4, conf modes.
double conf_ref(const OutputMode& m, double x) {
    if (m.name == "tanh") return std::min(m.vmin + 0.5 * (1.0 + std::tanh(x)), m.vmax);
    if (m.name == "exp") return m.vmin + std::min(std::exp(x), m.vmax - m.vmin);
    return (m.vmax - m.vmin) * sigmoid(x) + m.vmin;
}

}  // namespace

TEST_CASE("postprocess pts3d in every depth mode", "[dpt][postprocess]") {
    std::mt19937 rng(3);
    const Tensor raw = make_raw(3, rng);
    const OutputMode conf{"tanh", 1, 2};
    const OutputMode modes[] = {
        {"tanh", -kInf, kInf}, {"tanh", -0.5, 0.7}, {"tanh", -kInf, 0.3},
        {"linear", -kInf, kInf}, {"linear", -1.0, 2.0}, {"square", -kInf, kInf},
        {"exp", -kInf, kInf},
    };
    for (const OutputMode& m : modes) {
        const auto maps = nemo::nets::postprocess(raw, m, conf);
        REQUIRE(maps.pts3d.shape() == std::vector<int64_t>{2, 3, 5, 3});
        CHECK_FALSE(maps.conf.defined());  // three channels: pts3d only
        for (int64_t p = 0; p < 30; ++p) {
            const float* v = raw.data() + p * 3;
            const double d = std::sqrt(double(v[0]) * v[0] + double(v[1]) * v[1] +
                                       double(v[2]) * v[2]);
            for (int i = 0; i < 3; ++i) {
                double want;
                const double x = v[i];
                if (m.name == "tanh" || m.name == "linear") {
                    want = m.name == "tanh" ? std::tanh(x) : x;
                    if (!(m.vmin == -kInf && m.vmax == kInf))
                        want = std::min(std::max(want, m.vmin), m.vmax);
                } else {
                    const double dir = x / std::max(d, 1e-8);
                    want = dir * (m.name == "square" ? d * d : std::expm1(d));
                }
                expect_close(maps.pts3d.data()[p * 3 + i], want,
                             m.name + " [" + std::to_string(m.vmin) + ", " +
                                 std::to_string(m.vmax) + "] pixel " + std::to_string(p));
            }
        }
    }
}

TEST_CASE("postprocess conf, depth_scaled and masks", "[dpt][postprocess]") {
    std::mt19937 rng(5);
    const Tensor raw = make_raw(8, rng);
    const OutputMode depth{"linear", -kInf, kInf};
    const OutputMode modes[] = {
        {"tanh", 1.0, 2.0}, {"tanh", 1.0, 1.3}, {"exp", 1.0, kInf},
        {"exp", 0.5, 3.0},  {"sigmoid", 0.2, 5.0},
    };
    for (const OutputMode& m : modes) {
        const auto maps = nemo::nets::postprocess(raw, depth, m);
        for (const Tensor* t : {&maps.conf, &maps.depth_scaled, &maps.depth_scaled_conf,
                                &maps.mask, &maps.mask_full}) {
            REQUIRE(t->defined());
            REQUIRE(t->shape() == std::vector<int64_t>{2, 3, 5});
        }
        for (int64_t p = 0; p < 30; ++p) {
            const float* v = raw.data() + p * 8;
            const std::string at = m.name + " pixel " + std::to_string(p);
            expect_close(maps.conf.data()[p], conf_ref(m, v[3]), "conf " + at);
            const double sp = v[4] > 20 ? double(v[4]) : std::log1p(std::exp(double(v[4])));
            expect_close(maps.depth_scaled.data()[p], std::min(std::max(sp, 0.0), 3.0),
                         "depth_scaled " + at);
            expect_close(maps.depth_scaled_conf.data()[p], conf_ref(m, v[5]),
                         "depth_scaled_conf " + at);
            expect_close(maps.mask.data()[p], sigmoid(v[6]), "mask " + at);
            expect_close(maps.mask_full.data()[p], sigmoid(v[7]), "mask_full " + at);
        }
    }
}

TEST_CASE("postprocess fills only the maps the channels provide", "[dpt][postprocess]") {
    std::mt19937 rng(9);
    const OutputMode depth{"tanh", -1, 1}, conf{"tanh", 1, 2};
    const auto four = nemo::nets::postprocess(make_raw(4, rng), depth, conf);
    CHECK(four.conf.defined());
    CHECK_FALSE(four.depth_scaled.defined());
    const auto seven = nemo::nets::postprocess(make_raw(7, rng), depth, conf);
    CHECK(seven.mask.defined());
    CHECK_FALSE(seven.mask_full.defined());
    REQUIRE_THROWS_AS(nemo::nets::postprocess(make_raw(2, rng), depth, conf), nemo::Error);
    REQUIRE_THROWS_AS(nemo::nets::postprocess(make_raw(8, rng), {"cube", 0, 1}, conf),
                      nemo::Error);
    REQUIRE_THROWS_AS(nemo::nets::postprocess(make_raw(8, rng), depth, {"linear", 0, 1}),
                      nemo::Error);
}

TEST_CASE("linear head: Linear then pixel shuffle, fixed tanh modes", "[dpt][linear]") {
    const int64_t d = 5, p = 3, c = 4, g = 2, b = 2, rows = c * p * p;
    std::mt19937 rng(13);
    std::normal_distribution<float> n01(0.0f, 1.0f);
    Tensor w({rows, d}), bias({rows});
    for (float& v : w.values()) v = n01(rng);
    for (float& v : bias.values()) v = n01(rng);
    const std::string path = std::string(NEMO_BUILD_DIR) + "/test_postprocess_linear.safetensors";
    nemo::weights::SafeTensorsWriter writer;
    writer.add("head.proj.weight", w);
    writer.add("head.proj.bias", bias);
    writer.write(path);
    const auto file = nemo::weights::SafeTensorsFile::open(path);
    nemo::weights::Loader loader(file);
    nemo::weights::ModelConfig config;
    config.patch_size = int(p);
    const auto head = nemo::nets::LinearHead::load(loader, "head.", config);
    loader.finish();

    std::vector<Tensor> tokens = {Tensor({b, g * g, d}), Tensor({b, g * g, d})};
    for (Tensor& t : tokens)
        for (float& v : t.values()) v = n01(rng);
    const Tensor raw = head.forward_raw(tokens, g);
    REQUIRE(raw.shape() == std::vector<int64_t>{b, g * p, g * p, c});
    for (int64_t bi = 0; bi < b; ++bi)
        for (int64_t y = 0; y < g * p; ++y)
            for (int64_t x = 0; x < g * p; ++x)
                for (int64_t ch = 0; ch < c; ++ch) {
                    // Token (y / p, x / p) of the LAST map, output row (ch, y % p, x % p).
                    const int64_t row = (ch * p + y % p) * p + x % p;
                    const float* tok = tokens[1].data() + (bi * g * g + (y / p) * g + x / p) * d;
                    double want = bias.data()[row];
                    for (int64_t k = 0; k < d; ++k) want += double(tok[k]) * w.data()[row * d + k];
                    expect_close(raw.data()[((bi * g * p + y) * g * p + x) * c + ch], want,
                                 "raw");
                }
    const auto maps = head.forward(tokens, g);
    for (int64_t i = 0; i < b * g * p * g * p; ++i) {
        expect_close(maps.pts3d.data()[i * 3], std::tanh(double(raw.data()[i * c])), "pts3d");
        expect_close(maps.conf.data()[i], conf_ref({"tanh", 1, 2}, raw.data()[i * c + 3]),
                     "conf");
    }
    CHECK_FALSE(maps.depth_scaled.defined());
    REQUIRE_THROWS_AS(head.forward_raw(std::vector<Tensor>{Tensor({b, g * g, d + 1})}, g),
                      nemo::Error);
}
