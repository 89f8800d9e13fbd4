#include "kernels/scratch.hpp"

#include <memory>

#include "core/tensor.hpp"

namespace nemo::kernels {

namespace {

// From the one allocator: a big buffer is then its own huge-page mapping, where products
// write rows a page or more apart (a 4096 x 1152 float map: 19 MB over 4 KiB pages cost a
// third of the product's time in TLB misses).
struct ScratchBuf {
    std::shared_ptr<float[]> p;
    size_t n = 0;
};

ScratchBuf* thread_scratch() {
    thread_local ScratchBuf bufs[size_t(Scratch::count)];
    return bufs;
}

}  // namespace

float* scratch(Scratch slot, size_t n) {
    ScratchBuf& b = thread_scratch()[size_t(slot)];
    if (b.n < n) {
        b.p.reset();
        b.p = allocate_floats(int64_t(n));
        b.n = n;
    }
    return b.p.get();
}

void release_scratch() {
    // Each thread of the team frees its own (thread_local) pool; inside a parallel region
    // this runs on the calling thread alone.
#pragma omp parallel
    for (size_t i = 0; i < size_t(Scratch::count); ++i) thread_scratch()[i] = {};
    release_cached_blocks();
}

}  // namespace nemo::kernels
