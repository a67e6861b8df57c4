// Isotropic remeshing and connected components (src/ffi/cgal.rs).
#define CHDMESH_CGAL_IMPL
#include "cpp/cgal_common.h"

#include <CGAL/Polygon_mesh_processing/connected_components.h>
#include <CGAL/Polygon_mesh_processing/remesh.h>

#include <csignal>
#include <sstream>

#include "cpp/forked.h"

namespace PMP = CGAL::Polygon_mesh_processing;

namespace chdmesh {
namespace cgal {

using namespace cgal_impl;

namespace {

// A remesh that degenerate geometry can crash (a segfault in
// tangential_relaxation when coordinates collapse) runs in a child: the
// caller gets an error, never a dead process.
constexpr unsigned REMESH_TIME_LIMIT_S = 600;

CgalMesh remesh_here(rust::Slice<const double> xyz,
                     rust::Slice<const uint32_t> tri, double target_edge,
                     uint32_t iterations, bool protect_border) {
  Mesh m = build_mesh(xyz, tri);
  const bool was_closed = CGAL::is_closed(m);
  PMP::isotropic_remeshing(
      faces(m), target_edge, m,
      PMP::parameters::number_of_iterations(iterations)
          .protect_constraints(protect_border));
  m.collect_garbage();
  if (!m.is_valid(false))
    throw std::runtime_error("isotropic_remeshing produced an invalid mesh");
  if (was_closed && !CGAL::is_closed(m))
    throw std::runtime_error("isotropic_remeshing opened a closed surface");
  return export_mesh(m);
}

// The child's frame: status 0 and the mesh, or status 1 and the message.
std::string remesh_in_child(rust::Slice<const double> xyz,
                            rust::Slice<const uint32_t> tri, double target_edge,
                            uint32_t iterations, bool protect_border) {
  std::string buf;
  try {
    const CgalMesh out =
        remesh_here(xyz, tri, target_edge, iterations, protect_border);
    forked::put_scalar(buf, int32_t(0));
    forked::put_array(buf, out.xyz.data(), out.xyz.size());
    forked::put_array(buf, out.tri.data(), out.tri.size());
  } catch (const std::exception& e) {
    buf.clear();
    const std::string what = e.what();
    forked::put_scalar(buf, int32_t(1));
    forked::put_array(buf, what.data(), what.size());
  }
  return buf;
}

CgalMesh unpack_remesh(const forked::ForkResult& r) {
  if (!r.error.empty()) throw std::runtime_error(r.error);
  if (WIFSIGNALED(r.wstatus)) {
    const int sig = WTERMSIG(r.wstatus);
    std::ostringstream os;
    if (sig == SIGALRM)
      os << "isotropic_remeshing ran past its time limit of "
         << REMESH_TIME_LIMIT_S << " s";
    else
      os << "isotropic_remeshing crashed (signal " << sig << ", "
         << strsignal(sig) << "); degenerate or huge coordinates?";
    throw std::runtime_error(os.str());
  }
  forked::Reader rd{r.payload.data(), r.payload.data() + r.payload.size()};
  int32_t status = 1;
  rd.scalar(status);
  if (!r.framed || !rd.ok)
    throw std::runtime_error(
        "isotropic_remeshing: the child exited without a complete result");
  if (status != 0) {
    std::vector<char> message;
    rd.array<char>(message);
    throw std::runtime_error(std::string(message.begin(), message.end()));
  }
  CgalMesh out;
  rd.array<double>(out.xyz);
  rd.array<uint32_t>(out.tri);
  if (!rd.ok)
    throw std::runtime_error("isotropic_remeshing: a truncated result");
  return out;
}

}  // namespace

CgalMesh isotropic_remesh(rust::Slice<const double> xyz,
                          rust::Slice<const uint32_t> tri, double target_edge,
                          uint32_t iterations, bool protect_border) {
  if (!(target_edge > 0.0))
    throw std::invalid_argument("target edge length must be > 0");
  const auto r = forked::run_forked(
      [&] {
        return remesh_in_child(xyz, tri, target_edge, iterations,
                               protect_border);
      },
      REMESH_TIME_LIMIT_S);
  return unpack_remesh(r);
}

CgalMesh keep_largest_component(rust::Slice<const double> xyz,
                                rust::Slice<const uint32_t> tri) {
  Mesh m = build_mesh(xyz, tri);
  auto orig = m.add_property_map<face_descriptor, uint32_t>("f:orig", 0).first;
  for (face_descriptor f : m.faces()) orig[f] = uint32_t(f);
  PMP::keep_largest_connected_components(m, 1);
  // No collect_garbage(): it compacts by swapping and would reorder the
  // vertices and faces; export_mesh skips removed elements in index order.
  return export_mesh(m);
}

}  // namespace cgal
}  // namespace chdmesh
