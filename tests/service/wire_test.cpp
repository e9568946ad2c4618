// The wire's conversions (proto/convert.h, proto/address.h): each settings enum maps one to one
// between its name, our type and the wire, unspecified and unknown wire values are refused by
// name, and the loopback check agrees with itself on every spelling of an address.

#include <gtest/gtest.h>

#include "proto/address.h"
#include "proto/convert.h"

namespace shardcast::wire {
namespace {

TEST(Wire, EveryTraversalScheduleAndStrategyMapsOneToOne) {
  for (scene::Traversal t : scene::kAllTraversals) {
    const absl::StatusOr<scene::Traversal> back = from_proto(to_proto(t));
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(*back, t);
    const absl::StatusOr<v1::Traversal> parsed = parse_traversal(scene::to_string(t));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, to_proto(t));
  }
  for (gpu::Schedule s : {gpu::Schedule::kSinglePass, gpu::Schedule::kMultiPass}) {
    const absl::StatusOr<gpu::Schedule> back = from_proto(to_proto(s));
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(*back, s);
    EXPECT_EQ(*parse_schedule(gpu::to_string(s)), to_proto(s));
  }
  for (worker::Strategy s : {worker::Strategy::kRayPassing, worker::Strategy::kSortLast}) {
    const absl::StatusOr<worker::Strategy> back = from_proto(to_proto(s));
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(*back, s);
    EXPECT_EQ(*parse_strategy(worker::to_string(s)), to_proto(s));
  }
  EXPECT_EQ(to_proto(scene::Traversal::kExtendedAnisotropicChessboard), v1::TRAVERSAL_EACD);
  EXPECT_EQ(to_proto(gpu::Schedule::kMultiPass), v1::SCHEDULE_MULTI_PASS);
  EXPECT_EQ(to_proto(worker::Strategy::kSortLast), v1::STRATEGY_SORT_LAST);
}

TEST(Wire, UnspecifiedAndUnknownValuesAreRefusedByName) {
  const absl::StatusOr<scene::Traversal> unspecified = from_proto(v1::TRAVERSAL_UNSPECIFIED);
  EXPECT_EQ(unspecified.status().code(), absl::StatusCode::kInvalidArgument);
  const absl::StatusOr<scene::Traversal> nine = from_proto(static_cast<v1::Traversal>(9));
  EXPECT_EQ(nine.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(nine.status().message().find("traversal 9 is not one of dda, pc, acd, eacd"),
            absl::string_view::npos)
      << nine.status();
  EXPECT_EQ(from_proto(static_cast<v1::Schedule>(5)).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(from_proto(v1::STRATEGY_UNSPECIFIED).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(Wire, FlagsParseToTheWireAndEmptyIsUnspecified) {
  EXPECT_EQ(*parse_traversal(""), v1::TRAVERSAL_UNSPECIFIED);
  EXPECT_EQ(*parse_schedule(""), v1::SCHEDULE_UNSPECIFIED);
  EXPECT_EQ(*parse_strategy(""), v1::STRATEGY_UNSPECIFIED);
  const absl::StatusOr<v1::Traversal> bogus = parse_traversal("bogus");
  EXPECT_EQ(bogus.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bogus.status().message().find("unknown traversal \"bogus\""), absl::string_view::npos);
  for (const char* name : {"png", "jpeg", "raw", "exr"}) {
    const absl::StatusOr<v1::Encoding> encoding = parse_encoding(name);
    ASSERT_TRUE(encoding.ok()) << name;
    EXPECT_EQ(to_string(*encoding), name);
  }
  EXPECT_EQ(*parse_encoding("raw"), v1::ENCODING_RAW_RGBA8);
  for (const char* name : {"color", "depth", "primid"}) {
    const absl::StatusOr<v1::Channel> channel = parse_channel(name);
    ASSERT_TRUE(channel.ok()) << name;
    EXPECT_EQ(to_string(*channel), name);
  }
  EXPECT_EQ(parse_encoding("gif").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(parse_channel("normal").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(Wire, SettingsToTheWireSpecifyEverySetting) {
  const v1::RenderSettings s = to_proto(
      {scene::Traversal::kProximityClouds, gpu::Schedule::kMultiPass},
      worker::Strategy::kSortLast, /*overlap=*/false, /*balance=*/false);
  EXPECT_EQ(s.traversal(), v1::TRAVERSAL_PC);
  EXPECT_EQ(s.schedule(), v1::SCHEDULE_MULTI_PASS);
  EXPECT_EQ(s.strategy(), v1::STRATEGY_SORT_LAST);
  EXPECT_TRUE(s.has_no_overlap());
  EXPECT_TRUE(s.no_overlap());
  EXPECT_TRUE(s.has_balance());
  EXPECT_FALSE(s.balance());
}

TEST(Wire, LoopbackAddressesInEverySpelling) {
  for (const char* address :
       {"localhost:50051", "localhost", "127.0.0.1:50051", "127.1.2.3:9", "[::1]:50051", "[::1]",
        "::1", "ipv4:127.0.0.1:50051", "ipv6:[::1]:50051", "dns:///localhost:50051",
        "dns://8.8.8.8/localhost:50051"}) {
    EXPECT_TRUE(is_loopback(address)) << address;
  }
  for (const char* address : {"0.0.0.0:50051", "[::]:50051", "10.0.0.5:50051", "example.org:443",
                              "localhost.example.org:1", "[2001:db8::1]:50051", "128.0.0.1:5"}) {
    EXPECT_FALSE(is_loopback(address)) << address;
  }
  EXPECT_EQ(address_host("[2001:db8::1]:50051"), "2001:db8::1");
  EXPECT_EQ(address_host("head-node:50051"), "head-node");
  EXPECT_EQ(address_host("ipv4:10.1.2.3:7"), "10.1.2.3");
}

}  // namespace
}  // namespace shardcast::wire
