#include <catch2/catch.hpp>

#include "core/error.hpp"
#include "core/tensor.hpp"

using nemo::Tensor;

TEST_CASE("tensor: zero-filled, aligned, shape queries", "[core]") {
    Tensor t({2, 3, 5});
    REQUIRE(t.dim() == 3);
    REQUIRE(t.numel() == 30);
    REQUIRE(t.size(-1) == 5);
    REQUIRE(reinterpret_cast<uintptr_t>(t.data()) % Tensor::kAlignment == 0);
    for (float v : t.values()) REQUIRE(v == 0.0f);
    REQUIRE(t.shape_str() == "[2, 3, 5]");
}

TEST_CASE("tensor: views along the first axis share storage", "[core]") {
    Tensor t({4, 3});
    for (int i = 0; i < 12; ++i) t.data()[i] = float(i);
    Tensor row = t[2];
    REQUIRE(row.dim() == 1);
    REQUIRE(row.data()[0] == 6.0f);
    row.data()[1] = -1.0f;
    REQUIRE(t.data()[7] == -1.0f);
    Tensor s = t.slice(1, 3);
    REQUIRE(s.size(0) == 2);
    REQUIRE(s.data()[0] == 3.0f);
    REQUIRE(s.shares_storage(t));
    Tensor c = t.clone();
    c.data()[0] = 42.0f;
    REQUIRE(t.data()[0] == 0.0f);
}

TEST_CASE("tensor: reshape infers one dim and rejects bad shapes", "[core]") {
    Tensor t({6, 4});
    REQUIRE(t.reshape({-1, 8}).size(0) == 3);
    REQUIRE_THROWS_AS(t.reshape({5, -1}), nemo::Error);
    REQUIRE_THROWS_AS(t.reshape({-1, -1}), nemo::Error);
    REQUIRE_THROWS_AS(t[6], nemo::Error);
    REQUIRE_THROWS_AS(t.slice(2, 7), nemo::Error);
    REQUIRE_THROWS_AS(Tensor({1, 2, 3, 4, 5, 6}), nemo::Error);
}

TEST_CASE("tensor: cat0 concatenates rows and checks shapes", "[core]") {
    Tensor a = Tensor::from({1, 2}, std::vector<float>{1, 2});
    Tensor b = Tensor::from({2, 2}, std::vector<float>{3, 4, 5, 6});
    Tensor c = nemo::cat0(std::vector<Tensor>{a, b});
    REQUIRE(c.size(0) == 3);
    REQUIRE(c.data()[5] == 6.0f);
    Tensor d({1, 3});
    REQUIRE_THROWS_AS(nemo::cat0(std::vector<Tensor>{a, d}), nemo::Error);
}
