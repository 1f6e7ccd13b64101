// The models a server holds, so that repeated queries need not resend them (PutModel /
// GetModel, interfaces.md § Server).
//
// A model's id is its content: the hex of a 64-bit FNV-1a hash of the deterministic
// binary serialisation of the Model message, so that the same model put twice (by any
// client) gets the same id. Names (the bundled `paper-catheter`, a preloaded file's name)
// are aliases of such ids. Entries are immutable and shared: a request keeps its model
// alive while it runs.
#pragma once

#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "cathplan/v1/cathplan.pb.h"
#include "model/model.h"

namespace cathplan::server {

struct StoredModel {
  std::string id;
  v1::Model proto;
  Model model;  // validated
};

/// 16 hex digits of FNV-1a-64 over the deterministic serialisation of `model`.
std::string ModelId(const v1::Model& model);

class ModelStore {
 public:
  explicit ModelStore(int max_models) : max_models_(max_models) {}

  enum class PutResult { kAdded, kExisted, kFull };

  /// Stores a validated model under its content id (*id); kExisted when it is held
  /// already, kFull when max_models are held and it is not.
  PutResult Put(const v1::Model& proto, Model model, std::string* id);

  /// `name` becomes another id of the model held as `id`. False (and *why) when the name
  /// is taken by a different model, or looks like a content id.
  bool AddAlias(const std::string& name, const std::string& id, std::string* why);

  /// The model of an id or alias, or null.
  std::shared_ptr<const StoredModel> Find(const std::string& id_or_alias) const;

  int size() const;
  std::vector<std::string> Aliases() const;

 private:
  const int max_models_;
  mutable std::mutex mu_;
  std::map<std::string, std::shared_ptr<const StoredModel>> by_id_;
  std::map<std::string, std::string> aliases_;
};

}  // namespace cathplan::server
