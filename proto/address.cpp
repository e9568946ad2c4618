#include "proto/address.h"

#include <algorithm>
#include <array>

namespace shardcast::wire {

std::string address_host(std::string_view address) {
  // gRPC's target schemes that name a host; "dns://AUTHORITY/host:port" names a DNS server
  // before the host.
  for (std::string_view scheme : std::array<std::string_view, 3>{"dns:", "ipv4:", "ipv6:"}) {
    if (!address.starts_with(scheme)) continue;
    address.remove_prefix(scheme.size());
    if (address.starts_with("//")) address = address.substr(address.find('/', 2) + 1);
    break;
  }
  if (address.starts_with('[')) {
    const auto close = address.find(']');
    return std::string(address.substr(1, close == std::string_view::npos ? close : close - 1));
  }
  // More than one ':' is a bare IPv6 literal, without a port.
  if (std::count(address.begin(), address.end(), ':') > 1) return std::string(address);
  return std::string(address.substr(0, address.rfind(':')));
}

bool is_loopback(std::string_view address) {
  const std::string host = address_host(address);
  return host == "localhost" || host == "::1" || host.starts_with("127.");
}

}  // namespace shardcast::wire
