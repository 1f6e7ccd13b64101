// The DesignExperiment RPC's request and answer (calibration.md § design-experiment), apart
// from the handler in service.cc that resolves the model and runs it within the call: the
// request's checks and the options of `cathplan design-experiment`, and the answer.
#pragma once

#include <string>

#include "calibration/calibrate.h"
#include "cathplan/v1/cathplan.pb.h"

namespace cathplan::server {

/// The most current vectors and random candidates a request may ask for: the design's
/// exchange costs about count x candidates log-determinants of the parameters' size.
inline constexpr int kMaxDesignCount = 200;
inline constexpr int kMaxDesignCandidates = 1000;

/// The design's options from `request` for `model` (the zeros of the message read as the
/// command line's defaults). False with *why naming the field for a bad request.
bool DesignOptionsFromRequest(const v1::DesignExperimentRequest& request, const Model& model,
                              DesignOptions* out, std::string* why);

/// The answer: the current vectors, their contact states and the expected standard errors.
void ToProto(const ExperimentDesign& design, v1::DesignExperimentResponse* out);

}  // namespace cathplan::server
