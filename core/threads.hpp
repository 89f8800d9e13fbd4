#pragma once
// The one place that sets how many threads the engine uses (OpenMP underneath).

namespace nemo {

// Sets the thread count for all later engine calls; n <= 0 means "all cores".
void set_num_threads(int n);
int num_threads();

}  // namespace nemo
