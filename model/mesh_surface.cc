#include "model/mesh_surface.h"

namespace cathplan {

bool MakeMeshSurface(const v1::Mesh&, bool, bool, const std::string&, std::unique_ptr<Surface>*,
                     std::string* error) {
  *error = "surface.mesh is not supported by this build yet";
  return false;
}

}  // namespace cathplan
