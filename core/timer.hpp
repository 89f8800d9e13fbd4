#pragma once
// Scoped wall-clock timer: adds the elapsed seconds to a counter, or reports
// them through a callback, when it goes out of scope.
#include <chrono>
#include <functional>
#include <string>

namespace nemo {

class Stopwatch {
public:
    Stopwatch() : start_(std::chrono::steady_clock::now()) {}
    double seconds() const {
        return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
    }
    void restart() { start_ = std::chrono::steady_clock::now(); }

private:
    std::chrono::steady_clock::time_point start_;
};

class ScopedTimer {
public:
    // Adds the scope's duration to *total_seconds.
    explicit ScopedTimer(double* total_seconds) : total_(total_seconds) {}
    // Calls report(name, seconds) at the end of the scope.
    ScopedTimer(std::string name, std::function<void(const std::string&, double)> report)
        : name_(std::move(name)), report_(std::move(report)) {}
    ~ScopedTimer() {
        const double s = watch_.seconds();
        if (total_) *total_ += s;
        if (report_) report_(name_, s);
    }
    ScopedTimer(const ScopedTimer&) = delete;
    ScopedTimer& operator=(const ScopedTimer&) = delete;

private:
    Stopwatch watch_;
    double* total_ = nullptr;
    std::string name_;
    std::function<void(const std::string&, double)> report_;
};

}  // namespace nemo
