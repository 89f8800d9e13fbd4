#pragma once
// bfloat16: the upper 16 bits of a float32 (same exponent range, 8 significant bits).
// The one place its conversions are written; weights files, packed panels and the
// kernels' activation rounding all use these.
#include <bit>
#include <cstdint>

namespace nemo {

inline float bf16_to_f32(uint16_t b) { return std::bit_cast<float>(uint32_t(b) << 16); }

// Round to nearest, ties to even (as torch's .to(torch.bfloat16)); NaN stays a quiet NaN.
// Written as a select, not a branch, so loops over it vectorise.
inline uint16_t f32_to_bf16(float f) {
    const uint32_t x = std::bit_cast<uint32_t>(f);
    const uint32_t rounded = (x + 0x7fffu + ((x >> 16) & 1u)) >> 16;
    const uint32_t quiet_nan = (x >> 16) | 0x40u;
    return uint16_t((x & 0x7fffffffu) > 0x7f800000u ? quiet_nan : rounded);
}

// True when f is exactly a bf16 value (its low 16 bits are zero), so storing it as bf16
// loses nothing.
inline bool is_bf16_exact(float f) { return (std::bit_cast<uint32_t>(f) & 0xffffu) == 0; }

}  // namespace nemo
