#pragma once
// ClientError: what went wrong on the client's side of a connection, as a
// value. Control flow switches on `code`; `message` is for people and is only
// printed, so rewording it cannot change behaviour.
#include <cstdint>
#include <optional>
#include <ostream>
#include <string>
#include <string_view>

#include <tl/expected.hpp>

#include "proto/wire.h"

namespace posecast::client {

enum class ClientErrorCode : uint8_t {
  kTimeout = 1,  // nothing arrived before the deadline (the connection may still be fine)
  kConnect,      // resolve or connect failed: refused, unreachable, timed out
  kClosed,       // the peer closed the connection
  kIo,           // a send or receive failed on an open connection (reset, broken pipe)
  kProtocol,     // bytes that break PROTOCOL.md; `proto` holds the decoder's error when it named one
  kServerError,  // a CONTROL error reply; `server_code` is its code as sent
  kBadReply,     // a CONTROL reply that is valid JSON but not the reply PROTOCOL.md §4 describes
  kNoAvatars,    // the subscription holds no avatar: the server has none to stream
};

struct ClientError {
  ClientErrorCode code;
  std::string message = {};
  std::optional<proto::ProtoError> proto = {};  // kProtocol: what the decoder refused
  std::string server_code = {};                 // kServerError: data from the wire, never a switch
};

template <typename T>
using ClientResult = tl::expected<T, ClientError>;
using ClientFail = tl::unexpected<ClientError>;

std::string_view to_string(ClientErrorCode c);

// CONVENTIONS.md 11. A peer that breaks the protocol failed the client's
// checks (1); everything else here is a connection or input error (2).
int exit_code_for(ClientErrorCode c);

// The connection is gone, or never came up, for reasons a new connection to
// a restarted server can cure (`--reconnect`); kTimeout counts because a
// server that does not finish connect, handshake or subscribe in time is as
// good as gone (stream loops treat a short read timeout as "nothing yet"
// before asking). A refusal by the server (kServerError) or a protocol
// violation would only repeat.
bool is_connection_lost(ClientErrorCode c);

inline std::ostream& operator<<(std::ostream& os, const ClientError& e) { return os << e.message; }

}  // namespace posecast::client
