#pragma once
// Small helpers shared by the unit tests.
#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "core/error.hpp"

namespace test_util {

// n normal floats from a seeded mt19937.
inline std::vector<float> randn(size_t n, uint32_t seed, float mean = 0.0f, float sd = 1.0f) {
    std::mt19937 rng(seed);
    std::normal_distribution<float> d(mean, sd);
    std::vector<float> v(n);
    for (auto& x : v) x = d(rng);
    return v;
}

// The message of the nemo::Error that fn throws, or "" if it throws none.
inline std::string error_of(const std::function<void()>& fn) {
    try {
        fn();
    } catch (const nemo::Error& e) {
        return e.what();
    }
    return "";
}

}  // namespace test_util
