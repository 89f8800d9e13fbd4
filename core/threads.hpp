#pragma once
// The one place that sets how many threads the engine uses (OpenMP underneath).

namespace nemo {

// Sets the thread count for all later engine calls; n <= 0 means "all cores".
void set_num_threads(int n);
int num_threads();
// Sets the calling thread's count as set_num_threads(n) does and returns the previous one,
// for a caller that restores it: OpenMP keeps the count per calling thread, so a count
// set this way applies to this thread's later engine calls only.
int exchange_num_threads(int n);

}  // namespace nemo
