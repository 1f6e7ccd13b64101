// Between the library's types and the schema's messages (proto/cathplan/v1/cathplan.proto).
#pragma once

#include <string>

#include "cathplan/v1/cathplan.pb.h"
#include "solver/equilibrium.h"

namespace cathplan {

v1::Status ToProto(Status status);
v1::Solver ToProto(SolverKind solver);
SolverKind FromProto(v1::Solver solver);
Status FromProto(v1::Status status);
void ToProto(const Model& model, const EquilibriumResult& result, v1::Equilibrium* out);
/// Contact point k's state as a `Contact` message (contact.md).
void ToProto(const Model& model, int k, const ContactState& state, v1::Contact* out);
v1::Matrix ToProtoMatrix(const MatrixXd& m);

/// A repeated double as a vector (no checks: see CheckEquilibriumInput).
VectorXd ToVector(const google::protobuf::RepeatedField<double>& values);

}  // namespace cathplan
