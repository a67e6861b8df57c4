// C++ side of the Mesh_3 bridge (src/ffi/cgal_mesh3.rs): CGAL 5.5 Mesh_3 on a
// multi-label implicit domain, run in a fork()ed child. Only declarations
// here, so that the cxx-generated bridge code compiles quickly.
#pragma once

#include <cstdint>

#include "rust/cxx.h"

namespace chdmesh {
namespace mesh3 {

struct Mesh3Field;
struct Mesh3Criteria;
struct Mesh3Output;

// Meshes the domain whose label at a point is the argmax of the
// trilinearly interpolated channels (see src/ffi/cgal_mesh3.rs). Never throws: every
// failure, a crash or a time-out of the child included, is in `error`.
Mesh3Output mesh_labeled_field(const Mesh3Field& field,
                               rust::Slice<const uint8_t> channels,
                               rust::Slice<const uint8_t> labels,
                               rust::Slice<const double> seeds,
                               const Mesh3Criteria& criteria);

}  // namespace mesh3
}  // namespace chdmesh
