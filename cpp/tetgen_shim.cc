// TetGen 1.5.0 in a fork()ed child. Protocol on the result pipe (child ->
// parent), all little-endian host order:
//   u64 payload_len, then payload:
//     i32 status (0 = ok, otherwise the int TetGen threw, or -1 for a
//                 std::exception / unknown exception)
//     u64 n, n f64   points (3 per vertex)
//     u64 n, n i32   tets (4 per tet, 0-based)
//     u64 n, n f64   first tet attribute (region), n == 0 when none
//     u64 n, n i32   trifacemarkerlist of the output faces
//     u64 n, bytes   message (what() of a std::exception)
// TetGen's stdout goes to a memfd created by the parent, which the parent
// reads after waitpid() (so it survives a crash of the child) to parse the
// "Facet #a intersects facet #b" lines of -d and to quote TetGen's last
// words in error messages.
#include "cpp/tetgen_shim.h"
#include "cpp/forked.h"

#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <set>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include <tetgen.h>

#include "chdmesh/src/ffi/tetgen.rs.h"

namespace chdmesh {
namespace {

using forked::put_array;
using forked::read_full;
using forked::Reader;
using forked::write_all;

const char* code_meaning(int code) {
  switch (code) {
    case 1: return "out of memory";
    case 2: return "internal error in TetGen";
    case 3: return "a self-intersection was detected; use -d to list them";
    case 4: return "a very small input feature size was detected";
    case 5: return "two very close input facets were detected";
    case 10: return "an input error was detected";
    case 255: return "unknown exception in the TetGen child";
    default: return "unknown TetGen error code";
  }
}

// Runs in the child; never returns.
[[noreturn]] void child_main(int result_fd, int stdout_fd,
                             rust::Slice<const double> points,
                             rust::Slice<const int32_t> triangles,
                             const std::string& switches) {
  // TetGen prints with printf: send it to the capture file, line-buffered so
  // that what was printed before a crash is there for the parent.
  fflush(stdout);
  dup2(stdout_fd, STDOUT_FILENO);
  setvbuf(stdout, nullptr, _IOLBF, 0);

  int32_t status = 0;
  std::string message;
  // Deliberately never deleted: the child _exit()s, and TetGen's own
  // clean-up is what crashes on the error path.
  tetgenio* in = new tetgenio();
  tetgenio* out = new tetgenio();
  try {
    in->firstnumber = 0;
    in->numberofpoints = static_cast<int>(points.size() / 3);
    in->pointlist = new REAL[points.size()];
    std::copy(points.begin(), points.end(), in->pointlist);
    int nf = static_cast<int>(triangles.size() / 3);
    in->numberoffacets = nf;
    in->facetlist = new tetgenio::facet[nf];
    in->facetmarkerlist = new int[nf];
    for (int i = 0; i < nf; ++i) {
      tetgenio::facet& f = in->facetlist[i];
      tetgenio::init(&f);
      f.numberofpolygons = 1;
      f.polygonlist = new tetgenio::polygon[1];
      tetgenio::polygon& poly = f.polygonlist[0];
      tetgenio::init(&poly);
      poly.numberofvertices = 3;
      poly.vertexlist = new int[3];
      for (int k = 0; k < 3; ++k) poly.vertexlist[k] = triangles[3 * i + k];
      in->facetmarkerlist[i] = i + 1;
    }
    std::vector<char> sw(switches.begin(), switches.end());
    sw.push_back('\0');
    tetrahedralize(sw.data(), in, out);
  } catch (int code) {
    status = code == 0 ? 255 : code;
  } catch (const std::exception& e) {
    status = -1;
    message = e.what();
  } catch (...) {
    status = -1;
    message = "unknown exception";
  }
  fflush(stdout);

  std::string payload;
  payload.append(reinterpret_cast<const char*>(&status), sizeof status);
  if (status == 0) {
    int off = out->firstnumber;
    put_array(payload, out->pointlist,
              static_cast<uint64_t>(out->numberofpoints) * 3);
    std::vector<int32_t> tets;
    int nc = out->numberofcorners;
    tets.reserve(static_cast<size_t>(out->numberoftetrahedra) * 4);
    for (int t = 0; t < out->numberoftetrahedra; ++t)
      for (int k = 0; k < 4; ++k)
        tets.push_back(out->tetrahedronlist[t * nc + k] - off);
    put_array(payload, tets.data(), tets.size());
    std::vector<double> region;
    int na = out->numberoftetrahedronattributes;
    if (na > 0 && out->tetrahedronattributelist != nullptr) {
      region.reserve(out->numberoftetrahedra);
      for (int t = 0; t < out->numberoftetrahedra; ++t)
        region.push_back(out->tetrahedronattributelist[t * na]);
    }
    put_array(payload, region.data(), region.size());
    uint64_t nmark =
        out->trifacemarkerlist != nullptr ? out->numberoftrifaces : 0;
    put_array(payload, out->trifacemarkerlist, nmark);
  } else {
    for (int k = 0; k < 4; ++k) {
      uint64_t zero = 0;
      payload.append(reinterpret_cast<const char*>(&zero), sizeof zero);
    }
  }
  put_array(payload, message.data(), message.size());

  uint64_t len = payload.size();
  bool ok = write_all(result_fd, &len, sizeof len) &&
            write_all(result_fd, payload.data(), payload.size());
  ::close(result_fd);
  int code = status > 0 ? (status & 0xff) : (status < 0 ? 254 : 0);
  if (!ok) code = 253;
  _exit(code);
}

std::string read_fd_all(int fd) {
  std::string s;
  char buf[65536];
  off_t off = 0;
  for (;;) {
    ssize_t r = ::pread(fd, buf, sizeof buf, off);
    if (r < 0) {
      if (errno == EINTR) continue;
      break;
    }
    if (r == 0) break;
    s.append(buf, static_cast<size_t>(r));
    off += r;
  }
  return s;
}

// "Facet #a intersects facet #b" and "Facet #a duplicates facet #b".
void parse_pairs(const std::string& text, rust::Vec<int32_t>& out) {
  std::set<std::pair<int, int>> pairs;
  std::istringstream is(text);
  std::string line;
  while (std::getline(is, line)) {
    int a = 0, b = 0;
    const char* s = strstr(line.c_str(), "Facet #");
    if (s == nullptr) continue;
    if (sscanf(s, "Facet #%d intersects facet #%d", &a, &b) == 2 ||
        sscanf(s, "Facet #%d duplicates facet #%d", &a, &b) == 2) {
      if (a > b) std::swap(a, b);
      pairs.insert({a, b});
    }
  }
  for (const auto& p : pairs) {
    out.push_back(p.first);
    out.push_back(p.second);
  }
}

std::string last_words(const std::string& text) {
  // The last few non-empty lines, trimmed, joined with " / ".
  std::vector<std::string> lines;
  std::istringstream is(text);
  std::string line;
  while (std::getline(is, line)) {
    size_t b = line.find_first_not_of(" \t\r");
    if (b == std::string::npos) continue;
    lines.push_back(line.substr(b));
  }
  std::string s;
  size_t from = lines.size() > 3 ? lines.size() - 3 : 0;
  for (size_t i = from; i < lines.size(); ++i) {
    if (!s.empty()) s += " / ";
    s += lines[i];
  }
  return s;
}

}  // namespace

TetgenOutput run_tetgen(rust::Slice<const double> points,
                        rust::Slice<const int32_t> triangles,
                        rust::Str switches) {
  TetgenOutput res;
  res.has_region = false;
  std::string sw(switches.data(), switches.size());
  std::ostringstream what;
  what << points.size() / 3 << " vertices, " << triangles.size() / 3
       << " triangles, switches \"" << sw << "\"";

  int capture = memfd_create("chdmesh-tetgen-stdout", MFD_CLOEXEC);
  if (capture < 0) {
    FILE* f = tmpfile();
    capture = f != nullptr ? dup(fileno(f)) : -1;
    if (f != nullptr) fclose(f);
  }
  if (capture < 0) {
    res.error = std::string("tetgen: cannot create a capture file: ") +
                strerror(errno);
    return res;
  }
  int fds[2];
  if (pipe2(fds, O_CLOEXEC) != 0) {
    res.error = std::string("tetgen: pipe failed: ") + strerror(errno);
    ::close(capture);
    return res;
  }
  fflush(stdout);
  pid_t pid = fork();
  if (pid < 0) {
    res.error = std::string("tetgen: fork failed: ") + strerror(errno);
    ::close(fds[0]);
    ::close(fds[1]);
    ::close(capture);
    return res;
  }
  if (pid == 0) {
    ::close(fds[0]);
    child_main(fds[1], capture, points, triangles, sw);
  }
  ::close(fds[1]);

  // Read while the child writes (the pipe holds 64 KiB), then reap it.
  std::string payload;
  uint64_t len = 0;
  bool framed = read_full(fds[0], &len, sizeof len) == sizeof len;
  if (framed) {
    payload.resize(len);
    framed = read_full(fds[0], &payload[0], len) == len;
  }
  ::close(fds[0]);
  int wstatus = 0;
  while (waitpid(pid, &wstatus, 0) < 0 && errno == EINTR) {
  }
  std::string text = read_fd_all(capture);
  ::close(capture);
  std::string words = last_words(text);
  std::string tail = words.empty() ? "" : " (TetGen: " + words + ")";
  // Pairs printed by -d, whatever happened afterwards.
  parse_pairs(text, res.pairs);

  if (WIFSIGNALED(wstatus)) {
    int sig = WTERMSIG(wstatus);
    std::ostringstream os;
    os << "tetgen crashed (signal " << sig << ", " << strsignal(sig)
       << ") on " << what.str() << tail;
    res.error = os.str();
    return res;
  }
  int32_t status = 0;
  Reader rd{payload.data(), payload.data() + payload.size()};
  std::vector<char> message;
  if (framed) {
    rd.scalar(status);
    rd.array<double>(res.points);
    rd.array<int32_t>(res.tets);
    rd.array<double>(res.region);
    rd.array<int32_t>(res.face_markers);
    rd.array<char>(message);
  }
  int code = WIFEXITED(wstatus) ? WEXITSTATUS(wstatus) : -1;
  if (!framed || !rd.ok) {
    std::ostringstream os;
    os << "tetgen failed: child exited with code " << code
       << " without a complete result on " << what.str() << tail;
    res.error = os.str();
    return res;
  }
  if (status != 0) {
    std::ostringstream os;
    if (status < 0) {
      os << "tetgen failed: exception \""
         << std::string(message.begin(), message.end()) << "\" on "
         << what.str() << tail;
    } else {
      os << "tetgen failed: code " << status << " (" << code_meaning(status)
         << ") on " << what.str() << tail;
    }
    res.error = os.str();
    res.points.clear();
    res.tets.clear();
    res.region.clear();
    res.face_markers.clear();
    return res;
  }
  if (code != 0) {
    std::ostringstream os;
    os << "tetgen failed: child exited with code " << code << " on "
       << what.str() << tail;
    res.error = os.str();
    return res;
  }
  res.has_region = !res.region.empty();
  return res;
}

}  // namespace chdmesh
