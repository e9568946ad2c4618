#pragma once
// The service's addresses as the server's --listen and the clients' --server take them:
// HOST:PORT, [IPV6]:PORT, a bare host, or any of these after a gRPC scheme ("ipv4:", "dns:///").

#include <string>
#include <string_view>

namespace shardcast::wire {

// The host of `address`, without the port, the brackets of an IPv6 literal or a scheme.
std::string address_host(std::string_view address);

// Whether `address` names this machine's loopback: localhost, 127.0.0.0/8 or ::1.
bool is_loopback(std::string_view address);

}  // namespace shardcast::wire
