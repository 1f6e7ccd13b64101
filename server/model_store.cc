#include "server/model_store.h"

#include <cstdio>

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>

namespace cathplan::server {
namespace {

// Content ids are exactly this: names of that shape are refused as aliases so that an
// alias can never shadow a content id.
bool LooksLikeId(const std::string& s) {
  if (s.size() != 16) return false;
  for (char c : s) {
    if (!((c >= '0' && c <= '9') || (c >= 'a' && c <= 'f'))) return false;
  }
  return true;
}

}  // namespace

std::string ModelId(const v1::Model& model) {
  std::string bytes;
  {
    google::protobuf::io::StringOutputStream stream(&bytes);
    google::protobuf::io::CodedOutputStream out(&stream);
    out.SetSerializationDeterministic(true);
    model.SerializeToCodedStream(&out);
  }
  uint64_t h = 14695981039346656037ull;  // FNV-1a 64
  for (unsigned char c : bytes) {
    h ^= c;
    h *= 1099511628211ull;
  }
  char hex[17];
  std::snprintf(hex, sizeof hex, "%016llx", static_cast<unsigned long long>(h));
  return hex;
}

ModelStore::PutResult ModelStore::Put(const v1::Model& proto, Model model, std::string* id) {
  *id = ModelId(proto);
  std::lock_guard<std::mutex> lock(mu_);
  if (by_id_.count(*id)) return PutResult::kExisted;
  if (static_cast<int>(by_id_.size()) >= max_models_) return PutResult::kFull;
  auto entry = std::make_shared<StoredModel>();
  entry->id = *id;
  entry->proto = proto;
  entry->model = std::move(model);
  by_id_.emplace(*id, std::move(entry));
  return PutResult::kAdded;
}

bool ModelStore::AddAlias(const std::string& name, const std::string& id, std::string* why) {
  if (name.empty() || LooksLikeId(name)) {
    *why = "the name '" + name + "' cannot be a model id (empty, or 16 hex digits)";
    return false;
  }
  std::lock_guard<std::mutex> lock(mu_);
  auto it = aliases_.find(name);
  if (it != aliases_.end() && it->second != id) {
    *why = "the model id '" + name + "' is already taken by another model (" + it->second + ")";
    return false;
  }
  aliases_[name] = id;
  return true;
}

std::shared_ptr<const StoredModel> ModelStore::Find(const std::string& id_or_alias) const {
  std::lock_guard<std::mutex> lock(mu_);
  auto alias = aliases_.find(id_or_alias);
  const std::string& id = alias == aliases_.end() ? id_or_alias : alias->second;
  auto it = by_id_.find(id);
  return it == by_id_.end() ? nullptr : it->second;
}

int ModelStore::size() const {
  std::lock_guard<std::mutex> lock(mu_);
  return static_cast<int>(by_id_.size());
}

std::vector<std::string> ModelStore::Aliases() const {
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<std::string> names;
  for (const auto& [name, id] : aliases_) names.push_back(name);
  return names;
}

}  // namespace cathplan::server
