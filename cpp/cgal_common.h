// C++ side of the CGAL bridge (src/ffi/cgal.rs). CGAL 5.5 (Debian libcgal-dev,
// header-only), Surface_mesh over Exact_predicates_inexact_constructions_kernel.
//
// The first part (declarations) is all that the cxx-generated bridge code
// sees, so that it compiles in a second. The implementation files define
// CHDMESH_CGAL_IMPL before including this header to get the CGAL includes
// and the shared helpers (mesh import and export).
//
// Every function may throw (std::exception); cxx turns that into Err(what())
// on the Rust side because the bridge declares them `-> Result<...>`.
#pragma once

#include <cstdint>

#include "rust/cxx.h"

namespace chdmesh {
namespace cgal {

struct CgalMesh;

// Pairs of intersecting faces (PMP::self_intersections), flat: 2 per pair,
// each pair (smaller, larger), sorted. A degenerate face f appears as (f, f).
rust::Vec<uint32_t> self_intersections(rust::Slice<const double> xyz,
                                       rust::Slice<const uint32_t> tri);
bool does_self_intersect(rust::Slice<const double> xyz,
                         rust::Slice<const uint32_t> tri);
// Pairs (face of a, face of b), flat, sorted, whose closed triangles
// intersect (box_intersection_d + exact Do_intersect_3).
rust::Vec<uint32_t> intersecting_pairs_between(rust::Slice<const double> a_xyz,
                                               rust::Slice<const uint32_t> a_tri,
                                               rust::Slice<const double> b_xyz,
                                               rust::Slice<const uint32_t> b_tri);
// Pairs of faces of a triangle complex (faces may share vertices and
// edges, and an edge may have more than two faces) that meet anywhere else
// than in their shared vertices or edge; a collinear face f is (f, f).
rust::Vec<uint32_t> complex_intersections(rust::Slice<const double> xyz,
                                          rust::Slice<const uint32_t> tri);
// Bit 0: closed (no edge used by exactly one face); bit 1: the soup is a
// valid polygon mesh (PMP::is_polygon_soup_a_polygon_mesh).
uint8_t closed_manifold_bits(rust::Slice<const uint32_t> tri);

CgalMesh isotropic_remesh(rust::Slice<const double> xyz,
                          rust::Slice<const uint32_t> tri, double target_edge,
                          uint32_t iterations, bool protect_border);
CgalMesh keep_largest_component(rust::Slice<const double> xyz,
                                rust::Slice<const uint32_t> tri);
CgalMesh remove_self_intersections(rust::Slice<const double> xyz,
                                   rust::Slice<const uint32_t> tri);

}  // namespace cgal
}  // namespace chdmesh

#ifdef CHDMESH_CGAL_IMPL

#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/Polygon_mesh_processing/polygon_soup_to_polygon_mesh.h>
#include <CGAL/Surface_mesh.h>

#include <array>
#include <stdexcept>
#include <string>
#include <vector>

#include "chdmesh/src/ffi/cgal.rs.h"

namespace chdmesh {
namespace cgal_impl {

using K = CGAL::Exact_predicates_inexact_constructions_kernel;
using Point = K::Point_3;
using Mesh = CGAL::Surface_mesh<Point>;
using vertex_descriptor = Mesh::Vertex_index;
using face_descriptor = Mesh::Face_index;

// Checks the flat arrays (the Rust side has already checked them; this
// guards the C++ entry points on their own).
inline void check_arrays(rust::Slice<const double> xyz,
                         rust::Slice<const uint32_t> tri) {
  if (xyz.size() % 3 != 0 || tri.size() % 3 != 0)
    throw std::invalid_argument("flat arrays not a multiple of 3");
  const std::size_t n = xyz.size() / 3;
  for (uint32_t i : tri)
    if (i >= n) throw std::invalid_argument("triangle index out of range");
}

// The surface as a Surface_mesh with vertex i = input vertex i and face
// f = input triangle f. Throws unless the soup is a valid polygon mesh
// (edge- and vertex-manifold, consistently oriented, no repeated vertex).
inline Mesh build_mesh(rust::Slice<const double> xyz,
                       rust::Slice<const uint32_t> tri) {
  check_arrays(xyz, tri);
  std::vector<std::array<std::size_t, 3>> polys(tri.size() / 3);
  for (std::size_t f = 0; f < polys.size(); ++f)
    polys[f] = {tri[3 * f], tri[3 * f + 1], tri[3 * f + 2]};
  if (!CGAL::Polygon_mesh_processing::is_polygon_soup_a_polygon_mesh(polys))
    throw std::invalid_argument(
        "not a valid polygon mesh (CGAL needs an edge- and vertex-manifold, "
        "consistently oriented surface)");
  Mesh m;
  const std::size_t n = xyz.size() / 3;
  m.reserve(n, 3 * polys.size() / 2 + 3, polys.size());
  for (std::size_t i = 0; i < n; ++i)
    m.add_vertex(Point(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]));
  for (std::size_t f = 0; f < polys.size(); ++f) {
    face_descriptor fd =
        m.add_face(vertex_descriptor(static_cast<uint32_t>(polys[f][0])),
                   vertex_descriptor(static_cast<uint32_t>(polys[f][1])),
                   vertex_descriptor(static_cast<uint32_t>(polys[f][2])));
    if (fd == Mesh::null_face() || std::size_t(fd) != f)
      throw std::runtime_error("Surface_mesh::add_face failed on face " +
                               std::to_string(f));
  }
  return m;
}

// The live vertices and faces of m, compacted (vertices in index order,
// unused ones dropped), and for each face the value of the face property
// "f:orig" when it exists (otherwise empty).
inline cgal::CgalMesh export_mesh(const Mesh& m) {
  cgal::CgalMesh out;
  std::vector<uint32_t> idx(m.number_of_vertices() + m.number_of_removed_vertices(),
                            UINT32_MAX);
  std::vector<bool> used(idx.size(), false);
  for (face_descriptor f : m.faces())
    for (vertex_descriptor v : CGAL::vertices_around_face(m.halfedge(f), m))
      used[std::size_t(v)] = true;
  uint32_t next = 0;
  for (vertex_descriptor v : m.vertices()) {
    if (!used[std::size_t(v)]) continue;
    idx[std::size_t(v)] = next++;
    const Point& p = m.point(v);
    out.xyz.push_back(p.x());
    out.xyz.push_back(p.y());
    out.xyz.push_back(p.z());
  }
  auto orig = m.property_map<face_descriptor, uint32_t>("f:orig");
  for (face_descriptor f : m.faces()) {
    int k = 0;
    for (vertex_descriptor v : CGAL::vertices_around_face(m.halfedge(f), m)) {
      out.tri.push_back(idx[std::size_t(v)]);
      ++k;
    }
    if (k != 3) throw std::runtime_error("output face is not a triangle");
    if (orig.second) out.orig_face.push_back(orig.first[f]);
  }
  return out;
}

}  // namespace cgal_impl
}  // namespace chdmesh

#endif  // CHDMESH_CGAL_IMPL
