// Value types <-> clamp.v1 messages (internal). Nothing is validated here beyond what the
// messages cannot carry: NaN, wrong sizes and unknown enum numbers go to the server, whose
// INVALID_ARGUMENT names the field.
#pragma once

#include <vector>

#include "clamp/types.h"
#include "clamp/v1/planner.pb.h"

namespace clamp::detail {

namespace pb = ::clamp::v1;

pb::PredictConnectivityRequest ToProto(const std::vector<LinkQuery>& links,
                                       const PredictOptions& options);
pb::PredictConnectivityRequest ToProto(const LinkColumns& links, const PredictOptions& options);
pb::PlanFollowersRequest ToProto(const Team& team);

std::vector<LinkPrediction> LinksFromProto(const pb::PredictConnectivityResponse& response);
PredictionColumns ColumnsFromProto(const pb::PredictionColumns& columns);
Plan FromProto(const pb::PlanFollowersResponse& response);

}  // namespace clamp::detail
