#include "core/threads.hpp"

#include <omp.h>

namespace nemo {

void set_num_threads(int n) { omp_set_num_threads(n > 0 ? n : omp_get_num_procs()); }

int num_threads() { return omp_get_max_threads(); }

int exchange_num_threads(int n) {
    const int previous = omp_get_max_threads();
    set_num_threads(n);
    return previous;
}

}  // namespace nemo
