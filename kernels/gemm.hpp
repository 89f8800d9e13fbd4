#pragma once
// Matrix products. Row-major everywhere; ld* are row strides in elements.
//
//   linear():  Y[m,n] = epilogue(X[m,k] W[n,k]^T + b[n]) (+ R[m,n])
//              with W packed once at load time (PyTorch Linear/conv layout).
//   gemm():    C = alpha * op(A) op(B) + beta * C, packs on the fly; for the
//              backward passes and anything whose right operand changes per call.
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

#include "kernels/types.hpp"  // Epilogue, and kPanel: the width of the packed panels

namespace nemo::kernels {

// The arithmetic of a product with packed weights (a load option, docs/usage.md):
//   f32:  float products and sums, exact up to summation order.
//   bf16: weights rounded to bf16, and on CPUs with bf16 dot products (AVX-512 BF16) the
//         activations too, where they enter the product; sums in float.
//   int8: weights quantized symmetrically to int8 per output channel (one scale per row of
//         W), activations per row (token or pixel) where they enter the product, int32
//         sums, dequantized (with bias, activation and residual) in the store; on every
//         ISA (8-bit dot products where the CPU has them). Products with no int8 form
//         (attention, Winograd convolutions) and those the model keeps in floats under
//         int8 (the DPT head, the VJP layers) take float_precision(int8).
enum class Precision { f32, bf16, int8 };

const char* precision_name(Precision p);
// The precision of a product that has no int8 form, under the model's precision p: under
// int8, bf16 where this CPU has bf16 dot products (bf16_dot_available()), else f32 (bf16
// panels widened in f32 tiles ran the DPT head 1.3x slower than f32 panels with AVX2),
// decided when the weights are packed; p itself otherwise.
Precision float_precision(Precision p);

// W [n, k] row-major, rearranged once into the layout the microkernel streams: 32-bit
// float panels, or 16-bit bf16 panels (half the memory) when the precision is bf16 or
// every weight is a bf16 value already (as in a BF16 weights file), which loses nothing.
// The kernels widen bf16 panels exactly, so f32 results do not depend on the storage.
// Precision::int8: int8 panels (a quarter of the memory) with a scale and the int32 sum of
// the quantized values per output channel.
class PackedWeights {
public:
    PackedWeights() = default;
    static PackedWeights pack(const float* w, int64_t n, int64_t k,
                              Precision precision = Precision::f32);
    // The packed form of W^T [k, n], made from this one (W itself need not be kept), in
    // the same storage, with f32 arithmetic (what the VJPs need).
    PackedWeights transposed() const;
    // Weights whose panels were packed earlier (a pre-packed file): exactly one of f32 and
    // b16 holds the storage, of the size bytes() gives for n, k and that storage.
    static PackedWeights from_storage(int64_t n, int64_t k, Precision precision,
                                      std::shared_ptr<float[]> f32,
                                      std::shared_ptr<uint16_t[]> b16);
    // int8 weights packed earlier: i8_storage_bytes(n, k) of panels with values in
    // [-127, 127], and the n scales (finite, >= 0) and column sums of the panels.
    static PackedWeights from_i8_storage(int64_t n, int64_t k, std::shared_ptr<int8_t[]> panels,
                                         std::span<const float> scales,
                                         std::span<const int32_t> colsums);
    int64_t n() const { return n_; }
    int64_t k() const { return k_; }
    bool empty() const { return n_ == 0; }
    Precision precision() const { return precision_; }
    bool bf16_storage() const { return data16_ != nullptr; }
    bool i8_storage() const { return data8_ != nullptr; }
    size_t bytes() const;  // of the panels
    // The storage of weights [n, k] in 32-bit or bf16 panels, in bytes.
    static size_t storage_bytes(int64_t n, int64_t k, bool bf16);
    // The int8 panels of weights [n, k], in bytes (scales and sums apart).
    static size_t i8_storage_bytes(int64_t n, int64_t k);
    const float* data() const { return data_.get(); }          // f32 storage
    const uint16_t* data16() const { return data16_.get(); }   // bf16 storage
    const int8_t* data8() const { return data8_.get(); }       // int8 storage
    // int8 storage: per output channel, padded with zeros to whole panels.
    const float* scales() const { return scale_.get(); }
    const int32_t* colsums() const { return colsum_.get(); }

private:
    int64_t n_ = 0, k_ = 0;
    Precision precision_ = Precision::f32;
    std::shared_ptr<float[]> data_;
    std::shared_ptr<uint16_t[]> data16_;
    std::shared_ptr<int8_t[]> data8_;
    std::shared_ptr<float[]> scale_;
    std::shared_ptr<int32_t[]> colsum_;
    friend struct PackedAccess;
};

// Rows made for linear() by their producer (LayerNorm, or a product whose output feeds only
// such products) instead of by a pass of linear()'s own, in the form its tile reads
// (rows_form below): int8, each row quantized for the active ISA's int8 tile with one scale
// (Precision::int8 above); or bf16, each value rounded to the nearest bf16, rows of even
// length padded with a zero (the A operand of linear_bf16). Made for the ISA active at
// construction.
class QuantizedRows {
public:
    QuantizedRows() = default;
    // Storage for m rows of k values in form int8, or bf16 (needs bf16_dot_available()),
    // uninitialised.
    QuantizedRows(int64_t m, int64_t k, Precision form = Precision::int8);
    // The same in the calling thread's scratch (for linear()'s own pass over its input):
    // valid until that thread makes another one.
    static QuantizedRows in_scratch(int64_t m, int64_t k, Precision form);
    int64_t m() const { return m_; }
    int64_t k() const { return k_; }
    bool empty() const { return m_ == 0; }
    Precision form() const { return form_; }
    // Row i = x [k] in the form. Safe from several threads on other rows.
    void set_row(int64_t i, const float* x);
    // The same for rows [i0, i0 + count) of x (row stride ldx), across the threads.
    void set_rows(int64_t i0, int64_t count, const float* x, int64_t ldx);
    const void* row(int64_t i) const { return data_ + i * ld_ * bytes_; }
    int64_t ld() const { return ld_; }  // elements between rows
    const float* scales() const { return scales_; }  // int8: one per row

private:
    struct Layout {};
    QuantizedRows(Layout, int64_t m, int64_t k, Precision form);  // no storage yet
    int64_t scale_floats() const;
    int64_t floats() const;
    void place(float* storage);

    int64_t m_ = 0, k_ = 0, ld_ = 0;
    Precision form_ = Precision::int8;
    int bytes_ = 1, i8_form_ = 0;
    std::shared_ptr<float[]> buf_;
    float* scales_ = nullptr;
    uint8_t* data_ = nullptr;
};

// The form in which linear() with weights w takes rows from their producer: int8 for int8
// weights, bf16 for bf16 weights on a CPU with bf16 dot products (bf16_dot_available());
// f32 where it takes floats only.
Precision rows_form(const PackedWeights& w);

// Y = epilogue(X W^T + bias) + residual, in w's precision. bias and residual may be null.
// residual may alias y (in-place residual add); x must not alias y.
void linear(const float* x, int64_t m, int64_t ldx, const PackedWeights& w, const float* bias,
            float* y, int64_t ldy, Epilogue ep = Epilogue::none, const float* residual = nullptr,
            int64_t ldr = 0);

// linear() on rows made by their producer, in rows_form(w).
void linear(const QuantizedRows& x, const PackedWeights& w, const float* bias, float* y,
            int64_t ldy, Epilogue ep = Epilogue::none, const float* residual = nullptr,
            int64_t ldr = 0);
// y = the rows of epilogue(X W^T + bias) in y's form, for a product whose output feeds only
// products of that form (the MLP's fc1 -> fc2): each thread quantizes or rounds the rows it
// computed while they are in its cache, so the float rows never reach memory.
// y: [x.m(), w.n()].
void linear(const QuantizedRows& x, const PackedWeights& w, const float* bias, Epilogue ep,
            QuantizedRows& y);

// True when this CPU multiplies bf16 activations (Isa avx512bf16): then linear() with
// Precision::bf16 weights rounds x to bf16, and linear_bf16() may be called.
bool bf16_dot_available();
// linear() on activations already rounded to bf16, for producers that build their rows
// in bf16 (conv2d's patches): a16 [m, k] with row stride lda16 >= k, even, and a zero at
// column k when k is odd; w packed with Precision::bf16. Needs bf16_dot_available().
void linear_bf16(const uint16_t* a16, int64_t m, int64_t lda16, const PackedWeights& w,
                 const float* bias, float* y, int64_t ldy, Epilogue ep = Epilogue::none,
                 const float* residual = nullptr, int64_t ldr = 0);

// C[m,n] = alpha * op(A) op(B) + beta * C, op(A) is [m,k], op(B) is [k,n].
// beta == 0 overwrites C without reading it.
void gemm(bool trans_a, bool trans_b, int64_t m, int64_t n, int64_t k, float alpha,
          const float* a, int64_t lda, const float* b, int64_t ldb, float beta, float* c,
          int64_t ldc);

}  // namespace nemo::kernels
