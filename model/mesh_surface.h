// A closed triangle mesh as a smooth implicit surface (contact.md § One surface, any shape).
//
// The mesh is read from a file (OBJ or STL) or taken inline (vertices, faces), checked to be
// closed and consistently oriented, and replaced by a C^2 function h with the properties of
// model/surface.h whose zero set lies within `smoothing` of the triangles.
#pragma once

#include <memory>
#include <string>

#include "cathplan/v1/cathplan.pb.h"
#include "model/surface.h"

namespace cathplan {

/// Validates `mesh` (field names "surface.mesh.*" in *error) and builds its surface.
/// `allow_files`: whether `mesh.file` may be read (relative to `base_dir`, confined to it);
/// a model that arrived over the network must carry its mesh inline.
bool MakeMeshSurface(const v1::Mesh& mesh, bool inside, bool allow_files,
                     const std::string& base_dir, std::unique_ptr<Surface>* out,
                     std::string* error);

}  // namespace cathplan
