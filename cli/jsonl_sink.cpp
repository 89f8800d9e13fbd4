#include "cli/jsonl_sink.hpp"

#include <cerrno>
#include <cstring>
#include <fcntl.h>
#include <unistd.h>

#include "core/error.hpp"

namespace nemo::cli {

JsonlSink::JsonlSink(std::string path)
    : path_(std::move(path)), name_(path_ == "-" ? "stdout" : path_) {}

JsonlSink::~JsonlSink() {
    if (fd_ > STDOUT_FILENO) ::close(fd_);
}

bool JsonlSink::write_line(const std::string& line) {
    if (fd_ < 0) {
        fd_ = path_ == "-" ? STDOUT_FILENO
                           : ::open(path_.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
        NEMO_CHECK(fd_ >= 0, path_, ": cannot open for appending (", std::strerror(errno), ")");
    }
    // One write() per line: a regular file takes it whole; a pipe takes up to PIPE_BUF
    // bytes atomically and longer lines in pieces, so the loop finishes what it started.
    for (size_t done = 0; done < line.size();) {
        const ssize_t n = ::write(fd_, line.data() + done, line.size() - done);
        if (n < 0 && errno == EINTR) continue;
        if (n < 0 && errno == EPIPE) return false;
        NEMO_CHECK(n > 0, name_, ": cannot write (", std::strerror(errno), ")");
        done += size_t(n);
    }
    return true;
}

void JsonlSink::finish() {
    if (fd_ > STDOUT_FILENO)
        NEMO_CHECK(::fsync(fd_) == 0, path_, ": cannot sync (", std::strerror(errno), ")");
}

}  // namespace nemo::cli
