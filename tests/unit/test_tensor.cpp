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

TEST_CASE("allocate_floats: a freed big block serves the next request of its size", "[core]") {
#ifdef __SANITIZE_ADDRESS__
    SUCCEED("under ASan every block comes from the heap, so that its bounds are checked");
#else
    const int64_t big = int64_t(3) << 20;  // 12 MiB of floats: a block of its own
    nemo::release_cached_blocks();
    const float* first = nullptr;
    {
        const auto a = nemo::allocate_floats(big);
        first = a.get();
        a[big - 1] = 1.0f;  // the whole block is usable
        CHECK(reinterpret_cast<uintptr_t>(first) % (size_t(2) << 20) == 0);
    }
    {
        // The smallest cached block of at least the size and at most twice it.
        const auto b = nemo::allocate_floats(big - 1000);
        CHECK(b.get() == first);
        const auto c = nemo::allocate_floats(big);  // the cached one is taken: a fresh block
        CHECK(c.get() != first);
        c[big - 1] = 2.0f;
    }
    {
        // Too small for the cached blocks (less than half their size): a block of its own.
        const auto d = nemo::allocate_floats(big / 4);
        CHECK(d.get() != first);
        d[big / 4 - 1] = 3.0f;
    }
    nemo::release_cached_blocks();  // gives them back; later allocations map new ones
    const auto e = nemo::allocate_floats(big);
    e[0] = e[big - 1] = 4.0f;
    CHECK(e[big - 1] == 4.0f);
#endif
}
