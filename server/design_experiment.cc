#include "server/design_experiment.h"

#include <cmath>

#include "solver/proto_conversions.h"

namespace cathplan::server {

bool DesignOptionsFromRequest(const v1::DesignExperimentRequest& request, const Model& model,
                              DesignOptions* out, std::string* why) {
  DesignOptions& o = *out;
  o = DesignOptions();
  for (const std::string& g : request.fit()) o.groups.push_back(g);
  if (o.groups.empty()) o.groups = DefaultCalibrationGroups(model);
  if (request.count() == 0) {
    *why = "count must be > 0 (how many current vectors)";
    return false;
  }
  if (request.count() > static_cast<uint32_t>(kMaxDesignCount)) {
    *why = "count is " + std::to_string(request.count()) + ", more than this server's limit of " +
           std::to_string(kMaxDesignCount);
    return false;
  }
  o.count = static_cast<int>(request.count());
  if (request.candidates() != 0) {
    if (request.candidates() > static_cast<uint32_t>(kMaxDesignCandidates)) {
      *why = "candidates is " + std::to_string(request.candidates()) + ", more than this server's limit of " +
             std::to_string(kMaxDesignCandidates);
      return false;
    }
    o.candidates = static_cast<int>(request.candidates());
  }
  if (o.candidates < o.count) {
    *why = "candidates (" + std::to_string(o.candidates) + ") must be >= count (" + std::to_string(o.count) + ")";
    return false;
  }
  if (!std::isfinite(request.max_current()) || request.max_current() < 0.0) {
    *why = "max_current must be a number >= 0 (A; 0: from the model)";
    return false;
  }
  o.max_current = request.max_current();
  if (request.noise() != 0.0) {
    if (!std::isfinite(request.noise()) || request.noise() < 0.0) {
      *why = "noise must be a number > 0 (m; 0: 1e-4)";
      return false;
    }
    o.noise = request.noise();
  }
  // The seed's low 32 bits, as the command line's --seed; 0 reads as 1.
  o.seed = request.seed() == 0 ? 1u : static_cast<unsigned>(request.seed());
  return true;
}

void ToProto(const ExperimentDesign& d, v1::DesignExperimentResponse* out) {
  out->Clear();
  out->set_status(cathplan::ToProto(d.status));
  out->set_message(d.message);
  if (d.status != Status::kOk) return;
  for (size_t i = 0; i < d.currents.size(); ++i) {
    v1::CurrentVector* u = out->add_currents();
    for (int k = 0; k < d.currents[i].size(); ++k) u->add_values(d.currents[i][k]);
    out->add_in_contact(d.in_contact[i]);
  }
  for (size_t j = 0; j < d.info.size(); ++j) {
    v1::DesignExperimentParameter* p = out->add_parameters();
    p->set_name(d.info[j].name);
    p->set_group(d.info[j].group);
    p->set_unit(d.info[j].unit);
    p->set_identifiable(d.identifiable[j]);
    p->set_expected_standard_error(d.identifiable[j] ? d.expected_standard_error[j] : 0.0);
  }
  out->set_log_det(d.log_det);
}

}  // namespace cathplan::server
