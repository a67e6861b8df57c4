// Experimental self-intersection removal (src/ffi/cgal.rs).
#define CHDMESH_CGAL_IMPL
#include "cpp/cgal_common.h"

#include <CGAL/Polygon_mesh_processing/repair_self_intersections.h>

namespace PMP = CGAL::Polygon_mesh_processing;

namespace chdmesh {
namespace cgal {

using namespace cgal_impl;

CgalMesh remove_self_intersections(rust::Slice<const double> xyz,
                                   rust::Slice<const uint32_t> tri) {
  Mesh m = build_mesh(xyz, tri);
  const bool ok = PMP::experimental::remove_self_intersections(m);
  if (!ok)
    throw std::runtime_error(
        "remove_self_intersections could not remove all self-intersections");
  m.collect_garbage();
  if (!m.is_valid(false))
    throw std::runtime_error("remove_self_intersections produced an invalid mesh");
  return export_mesh(m);
}

}  // namespace cgal
}  // namespace chdmesh
