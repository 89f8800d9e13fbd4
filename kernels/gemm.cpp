// Cache-blocked, OpenMP-parallel GEMM over the active ISA's register tile
// (kernels/microkernels.hpp). B is packed into 32-column panels (PackedWeights once at
// load, gemm() per call; alpha is folded into that packing); A is read in place by the
// tile kernel, mr rows at a time.
#include "kernels/gemm.hpp"

#include <omp.h>

#include <algorithm>
#include <cstring>
#include <vector>

#include "core/bf16.hpp"
#include "core/error.hpp"
#include "core/tensor.hpp"
#include "kernels/microkernels.hpp"
#include "kernels/scratch.hpp"

namespace nemo::kernels {
namespace {

using detail::IsaKernels;
using detail::TileArgs;
using detail::bf16_panel_k;

// K block: the model's K (<= 768) runs as one block, so C is written once, epilogue
// included; measured faster than 384 or 512 on Zen 5 (A micro-panel 43 KB in L1, B
// panels from L2).
constexpr int64_t kKc = 768;
static_assert(kKc % 2 == 0, "a K block must start on a bf16 pair");
// Rows and columns of one thread's output tile (rows rounded to the ISA's mr).
constexpr int64_t kMcTarget = 112;
constexpr int64_t kNc = 16 * kPanel;

int64_t div_up(int64_t a, int64_t b) { return (a + b - 1) / b; }

}  // namespace

const char* precision_name(Precision p) {
    switch (p) {
        case Precision::f32: return "f32";
        case Precision::bf16: return "bf16";
        case Precision::int8: return "int8";
    }
    return "unknown";
}

void detail::pack_b(const float* b, int64_t sp, int64_t sj, int64_t k, int64_t n, float alpha,
                    float* dst) {
    const int64_t panels = div_up(n, kPanel);
#pragma omp parallel for schedule(static)
    for (int64_t q = 0; q < panels; ++q) {
        float* d = dst + q * k * kPanel;
        const int64_t j0 = q * kPanel, w = std::min<int64_t>(kPanel, n - j0);
        if (sj == 1) {
            for (int64_t p = 0; p < k; ++p) {
                for (int64_t c = 0; c < w; ++c) d[p * kPanel + c] = alpha * b[p * sp + j0 + c];
                std::fill(d + p * kPanel + w, d + (p + 1) * kPanel, 0.0f);
            }
        } else {
            // A row of the panel at a time: its kPanel source lines stay in L1 across
            // consecutive p, where a column at a time would stride over k rows of the panel.
            for (int64_t p = 0; p < k; ++p) {
                for (int64_t c = 0; c < w; ++c) d[p * kPanel + c] = alpha * b[p * sp + (j0 + c) * sj];
                std::fill(d + p * kPanel + w, d + (p + 1) * kPanel, 0.0f);
            }
        }
    }
}

void detail::pack_b16(const float* b, int64_t sp, int64_t sj, int64_t k, int64_t n,
                      uint16_t* dst) {
    const int64_t panels = div_up(n, kPanel), kp = bf16_panel_k(k);
#pragma omp parallel for schedule(static)
    for (int64_t q = 0; q < panels; ++q) {
        // A panel row is kPanel 32-bit words, word c = (B(p, c), B(p + 1, c)): written
        // whole, so the loop vectorises (B's row p + 1 past k is zero).
        uint32_t* d = reinterpret_cast<uint32_t*>(dst + q * kp * kPanel);
        const int64_t j0 = q * kPanel, w = std::min<int64_t>(kPanel, n - j0);
        for (int64_t p = 0; p < k; p += 2) {
            uint32_t* row = d + (p / 2) * kPanel;
            const float* lo = b + p * sp + j0 * sj;
            const float* hi = lo + sp;
            if (p + 1 < k)
                for (int64_t c = 0; c < w; ++c)
                    row[c] = uint32_t(f32_to_bf16(lo[c * sj])) | uint32_t(f32_to_bf16(hi[c * sj])) << 16;
            else
                for (int64_t c = 0; c < w; ++c) row[c] = f32_to_bf16(lo[c * sj]);
            std::fill(row + w, row + kPanel, 0u);
        }
    }
}

namespace {

// The right operand of the tiles: f32 panels (f) or bf16 panels (h) of kp rows each.
struct BPanels {
    const float* f = nullptr;
    const uint16_t* h = nullptr;
    int64_t kp = 0;
};

BPanels panels_of(const PackedWeights& w) {
    return {w.data(), w.data16(), w.bf16_storage() ? bf16_panel_k(w.k()) : w.k()};
}

// The left operand of the f32 and bf16 tiles, read in place (no packing): element (i, p) at
// f[i * si + p * sp], or bf16 rows h of stride ld16 (a QuantizedRows' bf16 form) for bf16
// arithmetic with tile_bf16.
struct ARows {
    const float* f = nullptr;
    int64_t si = 0, sp = 1;
    const uint16_t* h = nullptr;
    int64_t ld16 = 0;
    ARows from_row(int64_t i) const {
        ARows r = *this;
        if (h) r.h += i * ld16;
        else r.f += i * si;
        return r;
    }
};

struct Epi {
    const float* bias = nullptr;
    Epilogue act = Epilogue::none;
    const float* residual = nullptr;
    int64_t ldr = 0;
    Epi from_row(int64_t i) const {
        Epi e = *this;
        if (e.residual) e.residual += i * ldr;
        return e;
    }
};

// C[0 .. rows, j0 .. j0 + cols) (+)= A B over all K blocks, the epilogue applied once, after
// the last; on the calling thread. a, c and epi.residual start at the block's first row.
// accumulate: add to the existing C instead of overwriting it.
void tiles(const ARows& a, int64_t rows, const BPanels& bp, int64_t n, int64_t k, int64_t j0,
           int64_t cols, float* c, int64_t ldc, bool accumulate, const Epi& epi) {
    const IsaKernels& K = detail::active_kernels();
    const auto tile = a.h ? K.tile_bf16 : K.tile;
    const int mr = K.mr;
    for (int64_t p0 = 0;; p0 += kKc) {
        const int64_t kc = std::min(kKc, k - p0);
        const bool last = p0 + kc >= k;
        // One A row block (mr x kc) stays in L1 while the B panels stream from L2.
        for (int64_t ii = 0; ii < rows; ii += mr) {
            TileArgs t;
            t.kc = kc;
            if (a.h) {
                t.a16 = a.h + ii * a.ld16 + p0;
                t.a16_rstride = a.ld16;
            } else {
                t.a = a.f + ii * a.si + p0 * a.sp;
                t.a_stride = a.sp;
                t.a_rstride = a.si;
            }
            t.ldc = ldc;
            t.m = int(std::min<int64_t>(mr, rows - ii));
            t.accumulate = accumulate || p0 > 0;
            if (last) {
                t.act = epi.act;
                t.ldr = epi.ldr;
            }
            for (int64_t jj = 0; jj < cols; jj += kPanel) {
                const int64_t j = j0 + jj;
                // p0 is even (kKc is), so the bf16 offset is the same formula.
                const int64_t off = (j / kPanel) * bp.kp * kPanel + p0 * kPanel;
                if (bp.h) t.b16 = bp.h + off;
                else t.b = bp.f + off;
                t.c = c + ii * ldc + j;
                t.n = int(std::min<int64_t>(kPanel, n - j));
                if (last) {
                    t.bias = epi.bias ? epi.bias + j : nullptr;
                    t.residual = epi.residual ? epi.residual + ii * epi.ldr + j : nullptr;
                }
                tile(t);
            }
        }
        if (last) break;
    }
}

// The same with int8 arithmetic (one int32 sum over the whole k, then the epilogue) on
// rows [i0, i0 + rows) of a; c and epi.residual start at row i0.
void tiles_i8(const QuantizedRows& a, int64_t i0, int64_t rows, const PackedWeights& w,
              int64_t j0, int64_t cols, float* c, int64_t ldc, bool accumulate, const Epi& epi) {
    const IsaKernels& K = detail::active_kernels();
    const int64_t kp = detail::i8_panel_k(w.k());
    TileArgs t;
    t.kc = w.k();
    t.a8_rstride = a.ld();
    t.i8_form = K.i8_rows;
    t.ldc = ldc;
    t.accumulate = accumulate;
    t.act = epi.act;
    t.ldr = epi.ldr;
    for (int64_t ii = 0; ii < rows; ii += K.mr_i8) {
        t.a8 = a.row(i0 + ii);
        t.a_scale = a.scales() + i0 + ii;
        t.m = int(std::min<int64_t>(K.mr_i8, rows - ii));
        for (int64_t jj = 0; jj < cols; jj += kPanel) {
            const int64_t j = j0 + jj;
            t.b8 = w.data8() + (j / kPanel) * kp * kPanel;
            t.b_scale = w.scales() + j;
            t.b_colsum = w.colsums() + j;
            t.c = c + ii * ldc + j;
            t.n = int(std::min<int64_t>(kPanel, w.n() - j));
            t.bias = epi.bias ? epi.bias + j : nullptr;
            t.residual = epi.residual ? epi.residual + ii * epi.ldr + j : nullptr;
            K.tile_i8(t);
        }
    }
}

// The same on rows [i0, i0 + rows) made by their producer, in their form.
void tiles_rows(const QuantizedRows& a, int64_t i0, int64_t rows, const PackedWeights& w,
                int64_t j0, int64_t cols, float* c, int64_t ldc, bool accumulate, const Epi& epi) {
    if (a.form() == Precision::int8) {
        tiles_i8(a, i0, rows, w, j0, cols, c, ldc, accumulate, epi);
        return;
    }
    const ARows a16{.h = static_cast<const uint16_t*>(a.row(i0)), .ld16 = a.ld()};
    tiles(a16, rows, panels_of(w), w.n(), w.k(), j0, cols, c, ldc, accumulate, epi);
}

// Row blocks of about kMcTarget rows, a multiple of the tile's mr, in a number of blocks
// that is a multiple of `split` (so that as many threads get as many blocks).
int64_t row_block(int64_t m, int mr, int64_t split = 1) {
    const int64_t blocks = div_up(div_up(m, kMcTarget), split) * split;
    return div_up(div_up(m, blocks), mr) * mr;
}

int mr_of(const QuantizedRows& a) {
    const IsaKernels& K = detail::active_kernels();
    return a.form() == Precision::int8 ? K.mr_i8 : K.mr;
}

// fn(i0, rows, j0, cols) over the tiles of C [m, n] (row blocks of mc), across the threads.
template <class Fn>
void for_tiles(int64_t m, int64_t n, int64_t mc, const Fn& fn) {
    // Even column blocks too (768 = 2 x 384, not 512 + 256), so threads get similar work.
    const int64_t nc = div_up(div_up(n, div_up(n, kNc)), kPanel) * kPanel;
    const int64_t tiles_m = div_up(m, mc), tiles_n = div_up(n, nc);
#pragma omp parallel for collapse(2) schedule(dynamic, 1)
    for (int64_t ti = 0; ti < tiles_m; ++ti)
        for (int64_t tj = 0; tj < tiles_n; ++tj) {
            const int64_t i0 = ti * mc, j0 = tj * nc;
            fn(i0, std::min(mc, m - i0), j0, std::min(nc, n - j0));
        }
}

// C[m, n] (+)= A B, across the threads.
void run(const ARows& a, int64_t m, int64_t n, int64_t k, const BPanels& bp, float* c,
         int64_t ldc, bool accumulate, const Epi& epi) {
    for_tiles(m, n, row_block(m, detail::active_kernels().mr),
              [&](int64_t i0, int64_t rows, int64_t j0, int64_t cols) {
                  tiles(a.from_row(i0), rows, bp, n, k, j0, cols, c + i0 * ldc, ldc,
                        accumulate, epi.from_row(i0));
              });
}

// The same from rows made by their producer.
void run_rows(const QuantizedRows& a, const PackedWeights& w, float* c, int64_t ldc,
              bool accumulate, const Epi& epi) {
    for_tiles(a.m(), w.n(), row_block(a.m(), mr_of(a)),
              [&](int64_t i0, int64_t rows, int64_t j0, int64_t cols) {
                  tiles_rows(a, i0, rows, w, j0, cols, c + i0 * ldc, ldc, accumulate,
                             epi.from_row(i0));
              });
}

}  // namespace

// The largest k whose int32 sums cannot overflow in any form (u8: |sum| <= k * 255 * 127).
constexpr int64_t kMaxI8K = (int64_t(1) << 31) / (255 * 127);

struct PackedAccess {
    // W [n, k] quantized per row (output channel) into int8 panels, scales and column sums.
    static PackedWeights make_i8(const float* w, int64_t n, int64_t k) {
        NEMO_CHECK(k <= kMaxI8K, "PackedWeights::pack: k = ", k, " exceeds the int8 limit ", kMaxI8K);
        PackedWeights p;
        p.n_ = n;
        p.k_ = k;
        p.precision_ = Precision::int8;
        const int64_t panels = div_up(n, kPanel), kp = detail::i8_panel_k(k), np = panels * kPanel;
        std::shared_ptr<float[]> f = allocate_floats(panels * kPanel * kp / 4);
        p.data8_ = std::shared_ptr<int8_t[]>(f, reinterpret_cast<int8_t*>(f.get()));
        p.scale_ = std::shared_ptr<float[]>(new float[size_t(np)]());
        p.colsum_ = std::shared_ptr<int32_t[]>(new int32_t[size_t(np)]());
        const auto quantize = detail::generic_quantize_i8;
#pragma omp parallel for schedule(static)
        for (int64_t q = 0; q < panels; ++q) {
            int8_t* d = p.data8_.get() + q * kp * kPanel;
            std::vector<int8_t> row(static_cast<size_t>(kp));
            for (int64_t c = 0; c < kPanel; ++c) {
                const int64_t j = q * kPanel + c;
                if (j < n) p.scale_[j] = quantize(w + j * k, k, kp, row.data(), detail::I8Rows::s8);
                else std::fill(row.begin(), row.end(), int8_t(0));
                int32_t sum = 0;
                for (int64_t i = 0; i < kp; ++i) {
                    d[(i / 4) * 4 * kPanel + 4 * c + i % 4] = row[size_t(i)];
                    sum += row[size_t(i)];
                }
                p.colsum_[j] = sum;
            }
        }
        return p;
    }
    static PackedWeights make(int64_t n, int64_t k, bool bf16, Precision precision) {
        PackedWeights p;
        p.n_ = n;
        p.k_ = k;
        p.precision_ = precision;
        const int64_t panels = div_up(n, kPanel);
        if (bf16) {
            // Two bf16 per float of the one allocator (huge pages for big blocks).
            std::shared_ptr<float[]> f = allocate_floats(panels * kPanel * bf16_panel_k(k) / 2);
            p.data16_ = std::shared_ptr<uint16_t[]>(f, reinterpret_cast<uint16_t*>(f.get()));
        } else {
            p.data_ = allocate_floats(panels * kPanel * k);
        }
        return p;
    }
    // B(p, j) = src[p * sp + j * sj], k x n, into p's storage.
    static void fill(PackedWeights& p, const float* src, int64_t sp, int64_t sj) {
        // B has k' = p.k_ rows and n' = p.n_ columns.
        if (p.data16_) detail::pack_b16(src, sp, sj, p.k_, p.n_, p.data16_.get());
        else detail::pack_b(src, sp, sj, p.k_, p.n_, 1.0f, p.data_.get());
    }
};

size_t PackedWeights::storage_bytes(int64_t n, int64_t k, bool bf16) {
    const int64_t panels = div_up(n, kPanel);
    return bf16 ? size_t(panels * kPanel * bf16_panel_k(k)) * 2 : size_t(panels * kPanel * k) * 4;
}

size_t PackedWeights::i8_storage_bytes(int64_t n, int64_t k) {
    return size_t(div_up(n, kPanel) * kPanel * detail::i8_panel_k(k));
}

size_t PackedWeights::bytes() const {
    return data8_ ? i8_storage_bytes(n_, k_) : storage_bytes(n_, k_, data16_ != nullptr);
}

PackedWeights PackedWeights::pack(const float* w, int64_t n, int64_t k, Precision precision) {
    NEMO_CHECK(n > 0 && k >= 0, "PackedWeights::pack: bad weight shape [", n, ", ", k, "]");
    if (precision == Precision::int8) return PackedAccess::make_i8(w, n, k);
    bool bf16 = precision == Precision::bf16;
    if (!bf16) {
        bf16 = true;
#pragma omp parallel for reduction(&& : bf16) schedule(static)
        for (int64_t i = 0; i < n * k; ++i) bf16 = bf16 && is_bf16_exact(w[i]);
    }
    PackedWeights p = PackedAccess::make(n, k, bf16, precision);
    PackedAccess::fill(p, w, 1, k);  // B = W^T: B(p, j) = w[j * k + p]
    return p;
}

PackedWeights PackedWeights::from_storage(int64_t n, int64_t k, Precision precision,
                                          std::shared_ptr<float[]> f32,
                                          std::shared_ptr<uint16_t[]> b16) {
    NEMO_CHECK(n > 0 && k >= 0 && (f32 != nullptr) != (b16 != nullptr),
               "PackedWeights::from_storage: bad weights [", n, ", ", k, "]");
    PackedWeights p;
    p.n_ = n;
    p.k_ = k;
    p.precision_ = precision;
    p.data_ = std::move(f32);
    p.data16_ = std::move(b16);
    return p;
}

PackedWeights PackedWeights::from_i8_storage(int64_t n, int64_t k, std::shared_ptr<int8_t[]> panels,
                                             std::span<const float> scales,
                                             std::span<const int32_t> colsums) {
    NEMO_CHECK(n > 0 && k > 0 && k <= kMaxI8K && panels && int64_t(scales.size()) == n &&
                   int64_t(colsums.size()) == n,
               "PackedWeights::from_i8_storage: bad int8 weights [", n, ", ", k, "] with ",
               scales.size(), " scales and ", colsums.size(), " column sums");
    PackedWeights p;
    p.n_ = n;
    p.k_ = k;
    p.precision_ = Precision::int8;
    p.data8_ = std::move(panels);
    const int64_t np = div_up(n, kPanel) * kPanel;
    p.scale_ = std::shared_ptr<float[]>(new float[size_t(np)]());
    p.colsum_ = std::shared_ptr<int32_t[]>(new int32_t[size_t(np)]());
    std::copy(scales.begin(), scales.end(), p.scale_.get());
    std::copy(colsums.begin(), colsums.end(), p.colsum_.get());
    return p;
}

PackedWeights PackedWeights::transposed() const {
    NEMO_CHECK(!empty() && k_ > 0, "PackedWeights::transposed: empty weights");
    NEMO_CHECK(!data8_, "PackedWeights::transposed: int8 weights have no VJP form");
    // Unpack W [n, k] (panel q holds W[q*kPanel + c, p]), then pack W' = W^T, whose
    // B' = W'^T is W itself: B'(p, j) = W[p, j], a row-major read. bf16 values stay
    // bf16 values, so the storage carries over exactly.
    std::vector<float> w(size_t(n_ * k_));
    const int64_t kp = bf16_panel_k(k_);
#pragma omp parallel for schedule(static)
    for (int64_t q = 0; q < div_up(n_, kPanel); ++q)
        for (int64_t c = 0; c < std::min<int64_t>(kPanel, n_ - q * kPanel); ++c)
            for (int64_t p = 0; p < k_; ++p)
                w[size_t((q * kPanel + c) * k_ + p)] =
                    data16_ ? bf16_to_f32(data16_[(q * kp + p / 2 * 2) * kPanel + 2 * c + p % 2])
                            : data_[(q * k_ + p) * kPanel + c];
    PackedWeights t = PackedAccess::make(k_, n_, bf16_storage(), Precision::f32);
    PackedAccess::fill(t, w.data(), k_, 1);
    return t;
}

QuantizedRows::QuantizedRows(Layout, int64_t m, int64_t k, Precision form)
    : m_(m), k_(k), form_(form) {
    // The int32 bound is int8's; bf16 rows sum in float.
    NEMO_CHECK(m >= 0 && k > 0 && (form != Precision::int8 || k <= kMaxI8K),
               "QuantizedRows: bad shape [", m, ", ", k, "]");
    NEMO_CHECK(form == Precision::int8 || (form == Precision::bf16 && bf16_dot_available()),
               "QuantizedRows: no ", precision_name(form), " rows on this CPU");
    if (form == Precision::int8) {
        const detail::I8Rows i8 = detail::active_kernels().i8_rows;
        i8_form_ = int(i8);
        bytes_ = detail::i8_rows_bytes(i8);
        ld_ = detail::i8_panel_k(k);
    } else {
        bytes_ = 2;
        ld_ = bf16_panel_k(k);
    }
}

// The storage: the scales (int8), then the rows from a 64-byte boundary.
int64_t QuantizedRows::scale_floats() const {
    return form_ == Precision::int8 ? div_up(m_, 16) * 16 : 0;
}

int64_t QuantizedRows::floats() const { return scale_floats() + div_up(m_ * ld_ * bytes_, 4); }

void QuantizedRows::place(float* storage) {
    scales_ = storage;
    data_ = reinterpret_cast<uint8_t*>(storage + scale_floats());
}

QuantizedRows::QuantizedRows(int64_t m, int64_t k, Precision form)
    : QuantizedRows(Layout{}, m, k, form) {
    if (m == 0) return;
    buf_ = allocate_floats(floats());
    place(buf_.get());
}

QuantizedRows QuantizedRows::in_scratch(int64_t m, int64_t k, Precision form) {
    QuantizedRows q(Layout{}, m, k, form);
    if (m > 0) q.place(scratch(Scratch::gemm_input, size_t(q.floats())));
    return q;
}

void QuantizedRows::set_row(int64_t i, const float* x) {
    const IsaKernels& K = detail::active_kernels();
    void* dst = data_ + i * ld_ * bytes_;
    if (form_ == Precision::int8) {
        scales_[i] = K.quantize_i8(x, k_, ld_, dst, detail::I8Rows(i8_form_));
        return;
    }
    auto* row = static_cast<uint16_t*>(dst);
    K.round_bf16(x, row, k_);
    if (ld_ > k_) row[k_] = 0;
}

void QuantizedRows::set_rows(int64_t i0, int64_t count, const float* x, int64_t ldx) {
#pragma omp parallel for schedule(static) if (count * k_ > 32768)
    for (int64_t i = 0; i < count; ++i) set_row(i0 + i, x + i * ldx);
}

bool bf16_dot_available() { return detail::active_kernels().tile_bf16 != nullptr; }

Precision float_precision(Precision p) {
    if (p != Precision::int8) return p;
    return bf16_dot_available() ? Precision::bf16 : Precision::f32;
}

Precision rows_form(const PackedWeights& w) {
    if (w.i8_storage()) return Precision::int8;
    if (w.precision() == Precision::bf16 && w.bf16_storage() && bf16_dot_available())
        return Precision::bf16;
    return Precision::f32;
}

namespace {

// The epilogue of a product of k into y [m, n]: a residual that is y itself (without an
// activation) becomes accumulation onto y; one that overlaps y otherwise is copied into
// `copy` where the product runs in K blocks (k_blocks), whose later blocks would read what
// earlier ones overwrote (a copy is cheap next to the product).
Epi epilogue_into(float* y, int64_t ldy, int64_t m, int64_t n, int64_t k, bool k_blocks,
                  const float* bias, Epilogue ep, const float* residual, int64_t ldr,
                  bool& accumulate, std::vector<float>& copy) {
    NEMO_CHECK(m >= 0 && ldy >= n && (!residual || ldr >= n), "linear: bad strides for y [",
               m, ", ", n, "] (ldy ", ldy, "), ldr ", ldr);
    Epi epi{bias, ep, residual, ldr};
    accumulate = false;
    if (residual == y && ldr == ldy && ep == Epilogue::none) {
        accumulate = true;
        epi.residual = nullptr;
    } else if (residual && m > 0 && k_blocks && k > kKc) {
        const float* r_end = residual + (m - 1) * ldr + n;
        const float* y_end = y + (m - 1) * ldy + n;
        if (residual < y_end && y < r_end) {
            copy.resize(size_t(m * n));
            for (int64_t i = 0; i < m; ++i)
                std::memcpy(copy.data() + i * n, residual + i * ldr, size_t(n) * sizeof(float));
            epi.residual = copy.data();
            epi.ldr = n;
        }
    }
    return epi;
}

// linear() and linear_bf16(): A is x (f32) or a16 (bf16 rows), checked by the callers.
void linear_any(const float* x, int64_t ldx, const uint16_t* a16, int64_t lda16, int64_t m,
                const PackedWeights& w, const float* bias, float* y, int64_t ldy, Epilogue ep,
                const float* residual, int64_t ldr) {
    const int64_t n = w.n(), k = w.k();
    const Precision form = a16 ? Precision::bf16 : rows_form(w);
    bool accumulate = false;
    std::vector<float> res_copy;
    const Epi epi = epilogue_into(y, ldy, m, n, k, form != Precision::int8, bias, ep, residual,
                                  ldr, accumulate, res_copy);
    if (m == 0) return;
    if (!a16 && form != Precision::f32) {  // x quantized or rounded for the tile first
        QuantizedRows q = QuantizedRows::in_scratch(m, k, form);
        q.set_rows(0, m, x, ldx);
        run_rows(q, w, y, ldy, accumulate, epi);
        return;
    }
    run(ARows{x, ldx, 1, a16, lda16}, m, n, k, panels_of(w), y, ldy, accumulate, epi);
}

}  // namespace

void linear(const float* x, int64_t m, int64_t ldx, const PackedWeights& w, const float* bias,
            float* y, int64_t ldy, Epilogue ep, const float* residual, int64_t ldr) {
    NEMO_CHECK(!w.empty(), "linear: weights are not packed");
    NEMO_CHECK(ldx >= w.k(), "linear: row stride ", ldx, " of x [", m, ", ", w.k(), "] too small");
    linear_any(x, ldx, nullptr, 0, m, w, bias, y, ldy, ep, residual, ldr);
}

void linear_bf16(const uint16_t* a16, int64_t m, int64_t lda16, const PackedWeights& w,
                 const float* bias, float* y, int64_t ldy, Epilogue ep, const float* residual,
                 int64_t ldr) {
    NEMO_CHECK(!w.empty() && w.bf16_storage() && w.precision() == Precision::bf16,
               "linear_bf16: the weights are not packed with Precision::bf16");
    NEMO_CHECK(bf16_dot_available(), "linear_bf16: this CPU has no bf16 dot products");
    NEMO_CHECK(lda16 >= bf16_panel_k(w.k()) && lda16 % 2 == 0, "linear_bf16: row stride ",
               lda16, " of a16 [", m, ", ", w.k(), "] too small or odd");
    linear_any(nullptr, 0, a16, lda16, m, w, bias, y, ldy, ep, residual, ldr);
}

namespace {

void check_rows(const QuantizedRows& x, const PackedWeights& w) {
    NEMO_CHECK(!w.empty() && x.form() == rows_form(w), "linear: ", precision_name(x.form()),
               " rows for weights that take ", precision_name(rows_form(w)), " rows");
    NEMO_CHECK(x.k() == w.k(), "linear: rows of ", x.k(), " values for weights [", w.n(), ", ",
               w.k(), "]");
}

}  // namespace

void linear(const QuantizedRows& x, const PackedWeights& w, const float* bias, float* y,
            int64_t ldy, Epilogue ep, const float* residual, int64_t ldr) {
    check_rows(x, w);
    bool accumulate = false;
    std::vector<float> res_copy;
    const Epi epi = epilogue_into(y, ldy, x.m(), w.n(), w.k(), x.form() != Precision::int8,
                                  bias, ep, residual, ldr, accumulate, res_copy);
    if (x.empty()) return;
    run_rows(x, w, y, ldy, accumulate, epi);
}

void linear(const QuantizedRows& x, const PackedWeights& w, const float* bias, Epilogue ep,
            QuantizedRows& y) {
    check_rows(x, w);
    NEMO_CHECK(y.m() == x.m() && y.k() == w.n(), "linear: rows [", y.m(), ", ", y.k(),
               "] for the output of a product [", x.m(), ", ", w.n(), "]");
    // Whole rows per thread (int8 needs a row's every value for its scale), in as many
    // blocks per thread.
    const int64_t m = x.m(), n = w.n(), mc = row_block(m, mr_of(x), omp_get_max_threads());
#pragma omp parallel for schedule(dynamic, 1)
    for (int64_t i0 = 0; i0 < m; i0 += mc) {
        const int64_t rows = std::min(mc, m - i0);
        float* c = scratch(Scratch::gemm_rows, size_t(mc * n));
        tiles_rows(x, i0, rows, w, 0, n, c, n, false, Epi{bias, ep, nullptr, 0});
        for (int64_t i = 0; i < rows; ++i) y.set_row(i0 + i, c + i * n);
    }
}

void gemm(bool trans_a, bool trans_b, int64_t m, int64_t n, int64_t k, float alpha,
          const float* a, int64_t lda, const float* b, int64_t ldb, float beta, float* c,
          int64_t ldc) {
    NEMO_CHECK(m >= 0 && n >= 0 && k >= 0, "gemm: negative size m=", m, " n=", n, " k=", k);
    NEMO_CHECK(lda >= (trans_a ? m : k) && ldb >= (trans_b ? k : n) && ldc >= n,
               "gemm: leading dimension too small (lda ", lda, ", ldb ", ldb, ", ldc ", ldc,
               ") for m=", m, " n=", n, " k=", k);
    if (m == 0 || n == 0) return;
    if (beta != 0.0f && beta != 1.0f) {
#pragma omp parallel for schedule(static)
        for (int64_t i = 0; i < m; ++i)
            for (int64_t j = 0; j < n; ++j) c[i * ldc + j] *= beta;
    }
    if (k == 0 || alpha == 0.0f) {
        if (beta == 0.0f)
            for (int64_t i = 0; i < m; ++i) std::fill(c + i * ldc, c + i * ldc + n, 0.0f);
        return;
    }
    float* bpack = scratch(Scratch::gemm_b, size_t(div_up(n, kPanel) * kPanel * k));
    detail::pack_b(b, trans_b ? 1 : ldb, trans_b ? ldb : 1, k, n, alpha, bpack);
    run(ARows{a, trans_a ? 1 : lda, trans_a ? lda : 1}, m, n, k, BPanels{bpack, nullptr, k}, c,
        ldc, beta != 0.0f, Epi{});
}

}  // namespace nemo::kernels
