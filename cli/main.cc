// `cathplan`: the command line of interfaces.md § Command line.
#include <iostream>

#include <CLI/CLI.hpp>

#include "cli/cli_common.h"
#include "kkt/jacobians.h"
#include "kkt/solve.h"
#include "proto/json.h"
#include "solver/proto_conversions.h"

namespace cathplan::cli {
namespace {

struct EquilibriumArgs {
  std::string model;
  std::vector<double> currents;
  bool currents_given = false;
  std::string start;
  std::string solver = "default";
};

void AddEquilibriumFlags(CLI::App* cmd, EquilibriumArgs* a) {
  cmd->add_option("model", a->model, "model file (JSON) or bundled model name (paper-catheter)")
      ->required();
  cmd->add_option("--currents", a->currents, "coil currents u (A), comma-separated, 3 per actuator")
      ->delimiter(',')
      ->allow_extra_args(false)
      ->expected(1, 1 << 20);
  cmd->add_option("--start", a->start, "starting theta: an Equilibrium JSON file or a JSON list");
  cmd->add_option("--solver", a->solver, "default|newton|ipopt|ipopt-lbfgs|nlopt")
      ->check(CLI::IsMember({"default", "newton", "ipopt", "ipopt-lbfgs", "nlopt"}));
}

// Loads the model and the request of an equilibrium-like command.
struct Problem {
  v1::Model proto;
  Model model;
  VectorXd u, start;
  EquilibriumOptions options;
};

Problem ReadProblem(const EquilibriumArgs& a, const CLI::App* cmd) {
  Problem p;
  LoadModelOrThrow(a.model, &p.proto, &p.model);
  const bool given = cmd->count("--currents") > 0;
  p.u = given ? CheckedList(a.currents, p.model.num_currents(), "--currents")
              : VectorXd::Zero(p.model.num_currents());
  p.start = a.start.empty() ? VectorXd::Zero(p.model.num_dofs())
                            : ReadStartTheta(a.start, p.model.num_dofs());
  ParseSolverName(a.solver, &p.options.solver);
  return p;
}

int RunEquilibrium(const EquilibriumArgs& a, const CLI::App* cmd) {
  Problem p = ReadProblem(a, cmd);
  const EquilibriumResult r = SolveEquilibrium(p.model, p.u, p.start, p.options);
  v1::Equilibrium out;
  ToProto(p.model, r, &out);
  std::cout << proto::PrintJson(out) << std::endl;
  if (!r.is_success()) std::cerr << "cathplan: " << StatusName(r.status) << ": " << r.message << "\n";
  return ExitCodeFor(r.status);
}

int RunJacobian(const EquilibriumArgs& a, const CLI::App* cmd) {
  Problem p = ReadProblem(a, cmd);
  const EquilibriumResult r = SolveEquilibrium(p.model, p.u, p.start, p.options);
  v1::Jacobians out;
  ToProto(p.model, r, out.mutable_equilibrium());
  Status status = r.status;
  if (r.is_success()) {
    Data data(p.model);
    KktSystem kkt(p.model);
    Jacobians J;
    std::string why;
    if (ComputeJacobians(p.model, p.u, r, data, kkt, &J, &why)) {
      *out.mutable_kinematic() = ToProtoMatrix(J.J_tip_theta);
      *out.mutable_quasistatic() = ToProtoMatrix(J.dtheta_du);
      *out.mutable_tip() = ToProtoMatrix(J.J_tip_u);
      *out.mutable_surface() = ToProtoMatrix(J.J_surface_u);
      for (int i = 0; i < J.dlambda_du.size(); ++i) out.add_contact_force_gradient(J.dlambda_du[i]);
    } else {
      status = Status::kNotConverged;
      out.mutable_equilibrium()->set_status(ToProto(status));
      out.mutable_equilibrium()->set_message(why);
    }
  }
  std::cout << proto::PrintJson(out) << std::endl;
  if (status != Status::kOk) {
    std::cerr << "cathplan: " << StatusName(status) << ": " << out.equilibrium().message() << "\n";
  }
  return ExitCodeFor(status);
}

}  // namespace

int Main(int argc, char** argv) {
  CLI::App app{"cathplan: equilibria, Jacobians and task-space plans for MRI-actuated catheters"};
  app.require_subcommand(1);
  EquilibriumArgs eq_args;
  CLI::App* eq = app.add_subcommand("equilibrium", "quasistatic equilibrium of eq. (3)");
  AddEquilibriumFlags(eq, &eq_args);

  EquilibriumArgs jac_args;
  CLI::App* jac = app.add_subcommand("jacobian", "the Jacobians J_k, J_q, tip and surface at the equilibrium");
  AddEquilibriumFlags(jac, &jac_args);

  if (argc > 1 && argv[1][0] != '-') {
    // CLI11 would only say "a subcommand is required": name the unknown one.
    bool known = false;
    std::string names;
    for (const CLI::App* sub : app.get_subcommands({})) {
      known = known || sub->get_name() == argv[1];
      names += (names.empty() ? "" : ", ") + sub->get_name();
    }
    if (!known) {
      std::cerr << "cathplan: unknown subcommand '" << argv[1] << "' (expected one of: " << names << ")\n";
      return kExitBadInput;
    }
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "cathplan: " << e.what() << "\n";
    return kExitBadInput;
  }
  try {
    if (eq->parsed()) return RunEquilibrium(eq_args, eq);
    if (jac->parsed()) return RunJacobian(jac_args, jac);
  } catch (const BadInput& e) {
    std::cerr << "cathplan: " << e.what() << "\n";
    return kExitBadInput;
  }
  return kExitBadInput;
}

}  // namespace cathplan::cli

int main(int argc, char** argv) { return cathplan::cli::Main(argc, argv); }
