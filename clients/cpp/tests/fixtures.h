// The fixtures written by crates/server/examples/write_client_fixtures.rs (scripts/test
// writes them into target/cpp-client/fixtures): requests as binary protobuf with the Rust
// side's answers, or the code and message the server refuses them with. The directory is
// $CLAMP_FIXTURES_DIR, else the CMake variable CLAMP_CLIENT_FIXTURES_DIR.
#pragma once

#include <ostream>
#include <string>
#include <vector>

#include "clamp/types.h"
#include "clamp/v1/planner.pb.h"

namespace clamp_test {

struct Case {
  std::string kind;  // predict, predict_error, plan, plan_error
  std::string name;
};

// Printed by gtest as the parameter's value ("plan/paper_team_exact").
inline void PrintTo(const Case& c, std::ostream* out) { *out << c.kind << "/" << c.name; }

struct Manifest {
  int max_links = 0;  // the --max-links the server must run with
  std::vector<Case> cases;
};

std::string FixturesDir();
// nullptr when there is no manifest.txt (the writer has not run).
const Manifest* LoadManifest();
// The cases of one kind (empty without a manifest): the tests' parameters.
std::vector<Case> CasesOf(const std::string& kind);

// Reads DIR/FILE into `message`; throws std::runtime_error if missing or undecodable.
void LoadMessage(const std::string& file, google::protobuf::Message* message);
// The expected refusal: DIR/NAME.status.txt, "CODE\nmessage\n".
void LoadStatus(const std::string& name, std::string* code, std::string* message);

// Fixture requests as the client's value types (the reverse of the library's conversion).
std::vector<clamp::LinkQuery> LinksFromRequest(const clamp::v1::PredictConnectivityRequest& r);
clamp::LinkColumns ColumnsFromRequest(const clamp::v1::LinkColumns& columns);
clamp::PredictOptions OptionsFromRequest(const clamp::v1::PredictConnectivityRequest& r);
clamp::Team TeamFromRequest(const clamp::v1::PlanFollowersRequest& r);

// true when `a` and `b` are the same message, unset fields equal to their defaults, NaN equal
// to NaN; otherwise `difference` says where they differ.
bool Equivalent(const google::protobuf::Message& a, const google::protobuf::Message& b,
                std::string* difference);

}  // namespace clamp_test
