#include "client/client_error.h"

#include "client/exit_codes.h"

namespace posecast::client {

std::string_view to_string(ClientErrorCode c) {
  switch (c) {
    case ClientErrorCode::kTimeout: return "timeout";
    case ClientErrorCode::kConnect: return "connect";
    case ClientErrorCode::kClosed: return "closed";
    case ClientErrorCode::kIo: return "io";
    case ClientErrorCode::kProtocol: return "protocol";
    case ClientErrorCode::kServerError: return "server_error";
    case ClientErrorCode::kBadReply: return "bad_reply";
    case ClientErrorCode::kNoAvatars: return "no_avatars";
  }
  return "unknown";
}

int exit_code_for(ClientErrorCode c) {
  switch (c) {
    case ClientErrorCode::kProtocol:
    case ClientErrorCode::kBadReply: return kExitCheckFailed;
    case ClientErrorCode::kTimeout:
    case ClientErrorCode::kConnect:
    case ClientErrorCode::kClosed:
    case ClientErrorCode::kIo:
    case ClientErrorCode::kServerError:
    case ClientErrorCode::kNoAvatars: return kExitUsage;
  }
  return kExitUsage;
}

bool is_connection_lost(ClientErrorCode c) {
  switch (c) {
    case ClientErrorCode::kTimeout:
    case ClientErrorCode::kConnect:
    case ClientErrorCode::kClosed:
    case ClientErrorCode::kIo: return true;
    case ClientErrorCode::kProtocol:
    case ClientErrorCode::kServerError:
    case ClientErrorCode::kBadReply:
    case ClientErrorCode::kNoAvatars: return false;
  }
  return false;
}

}  // namespace posecast::client
