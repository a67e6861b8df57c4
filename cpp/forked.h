// Running C++ library code in a fork()ed child (TetGen, CGAL Mesh_3): the
// framing helpers both sides of the result pipe use, and run_forked().
//
// Protocol: the child writes one frame, a u64 length then the payload, and
// leaves with _exit() (no destructors, no atexit handlers); the parent reads
// while the child writes (a pipe holds 64 KiB), then waitpid()s. A child that
// dies by a signal, or exits without a whole frame, is reported by the
// caller from the ForkResult; nothing can take the parent down.
#pragma once

#include <errno.h>
#include <fcntl.h>
#include <string.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <functional>
#include <string>

namespace chdmesh {
namespace forked {

inline bool write_all(int fd, const void* data, size_t len) {
  const char* p = static_cast<const char*>(data);
  while (len > 0) {
    ssize_t w = ::write(fd, p, len);
    if (w < 0) {
      if (errno == EINTR) continue;
      return false;
    }
    p += w;
    len -= static_cast<size_t>(w);
  }
  return true;
}

// Reads until len bytes or EOF; returns the number of bytes read.
inline size_t read_full(int fd, void* data, size_t len) {
  char* p = static_cast<char*>(data);
  size_t got = 0;
  while (got < len) {
    ssize_t r = ::read(fd, p + got, len - got);
    if (r < 0) {
      if (errno == EINTR) continue;
      break;
    }
    if (r == 0) break;
    got += static_cast<size_t>(r);
  }
  return got;
}

template <typename T>
void put_scalar(std::string& buf, const T& v) {
  buf.append(reinterpret_cast<const char*>(&v), sizeof v);
}

template <typename T>
void put_array(std::string& buf, const T* data, uint64_t n) {
  put_scalar(buf, n);
  if (n > 0) buf.append(reinterpret_cast<const char*>(data), n * sizeof(T));
}

// Reads a payload written with put_scalar / put_array; `ok` turns false on
// the first short read and stays false.
struct Reader {
  const char* p;
  const char* end;
  bool ok = true;
  template <typename T>
  bool scalar(T& v) {
    if (end - p < static_cast<ptrdiff_t>(sizeof(T))) return ok = false;
    memcpy(&v, p, sizeof(T));
    p += sizeof(T);
    return true;
  }
  template <typename T, typename V>
  bool array(V& out) {
    uint64_t n = 0;
    if (!scalar(n)) return false;
    if (static_cast<uint64_t>(end - p) / sizeof(T) < n) return ok = false;
    out.reserve(n);
    for (uint64_t i = 0; i < n; ++i) {
      T v;
      memcpy(&v, p, sizeof(T));
      p += sizeof(T);
      out.push_back(v);
    }
    return true;
  }
};

// What came back from a child.
struct ForkResult {
  std::string error;    // fork or pipe failure (nothing ran)
  bool framed = false;  // a whole frame arrived
  std::string payload;
  int wstatus = 0;
};

// Runs `work` in a child that is killed by SIGALRM after `seconds` (0 = no
// limit); `work` returns the payload. The child never returns into the
// caller's code: it writes the frame and _exit()s.
inline ForkResult run_forked(const std::function<std::string()>& work,
                             unsigned seconds) {
  ForkResult res;
  int fds[2];
  if (pipe2(fds, O_CLOEXEC) != 0) {
    res.error = std::string("pipe failed: ") + strerror(errno);
    return res;
  }
  fflush(stdout);
  fflush(stderr);
  pid_t pid = fork();
  if (pid < 0) {
    res.error = std::string("fork failed: ") + strerror(errno);
    ::close(fds[0]);
    ::close(fds[1]);
    return res;
  }
  if (pid == 0) {
    ::close(fds[0]);
    if (seconds > 0) alarm(seconds);
    std::string payload = work();
    uint64_t len = payload.size();
    bool ok = write_all(fds[1], &len, sizeof len) &&
              write_all(fds[1], payload.data(), payload.size());
    _exit(ok ? 0 : 3);
  }
  ::close(fds[1]);
  uint64_t len = 0;
  res.framed = read_full(fds[0], &len, sizeof len) == sizeof len;
  if (res.framed) {
    res.payload.resize(len);
    res.framed = read_full(fds[0], &res.payload[0], len) == len;
  }
  ::close(fds[0]);
  while (waitpid(pid, &res.wstatus, 0) < 0 && errno == EINTR) {
  }
  return res;
}

}  // namespace forked
}  // namespace chdmesh
