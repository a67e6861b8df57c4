// Isotropic remeshing and connected components (src/cgal.rs).
#define CHDMESH_CGAL_IMPL
#include "cpp/cgal_common.h"

#include <CGAL/Polygon_mesh_processing/connected_components.h>
#include <CGAL/Polygon_mesh_processing/remesh.h>

namespace PMP = CGAL::Polygon_mesh_processing;

namespace chdmesh {
namespace cgal {

using namespace cgal_impl;

CgalMesh isotropic_remesh(rust::Slice<const double> xyz,
                          rust::Slice<const uint32_t> tri, double target_edge,
                          uint32_t iterations, bool protect_border) {
  if (!(target_edge > 0.0))
    throw std::invalid_argument("target edge length must be > 0");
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
