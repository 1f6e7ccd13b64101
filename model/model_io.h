// Building a validated Model from its proto3 message or JSON file (model.md § File format).
#pragma once

#include <string>

#include "cathplan/v1/cathplan.pb.h"
#include "model/mesh_surface.h"
#include "model/model.h"

namespace cathplan {

/// Where a model came from, for what it may refer to.
struct ModelSource {
  /// A mesh's `file` may be read only for a local model file (the command line, or a file
  /// of `serve --models DIR`), relative to this folder and confined to it; a model sent to
  /// the server carries its mesh inline (contact.md).
  bool allow_files = false;
  std::string base_dir;
  /// The most triangles a mesh may have (a server passes its --max-mesh-triangles).
  int max_mesh_triangles = kMaxMeshTriangles;
};

/// Validates every rule of model.md and contact.md and fills *model. On a broken rule
/// returns false and names the field and the rule in *error ("links[3].length must be > 0").
bool ModelFromProto(const v1::Model& proto, Model* model, std::string* error,
                    const ModelSource& source = {});

/// Parses proto3 JSON (unknown fields are an error), then validates.
bool ParseModelJson(const std::string& json, v1::Model* proto, Model* model, std::string* error,
                    const ModelSource& source = {});

/// Reads a model file, or a bundled model by name (`paper-catheter`): the name wins only
/// when no such file exists.
bool LoadModel(const std::string& path_or_name, v1::Model* proto, Model* model,
               std::string* error);

/// The JSON text of a bundled model, or empty when there is none of that name.
std::string BundledModelJson(const std::string& name);

/// Checks a list of numbers for size and finiteness; names it `field` in *error.
bool CheckVector(const google::protobuf::RepeatedField<double>& values, int size,
                 const std::string& field, std::string* error);

}  // namespace cathplan
