// The gRPC listener's credentials from the ServerConfig's tls_* fields: plaintext, TLS
// (tls_cert + tls_key), or mutual TLS (also tls_client_ca: a client must present a certificate
// that verifies against that CA). The PEM files are read and checked here, once, at start, so a
// bad file stops the server with a message naming the field instead of a gRPC handshake log line
// at the first connection.
//
// Threading: pure function (reads files).
#ifndef SERVER_TLS_H_
#define SERVER_TLS_H_

#include <grpcpp/security/server_credentials.h>

#include <memory>

#include "absl/status/statusor.h"
#include "bandit/server/v1/server_config.pb.h"

namespace server {

// InsecureServerCredentials when tls_cert is empty; else SslServerCredentials over the files.
// Errors (each names the field, "config.tls_key /path: ..."; never prints key material):
//   NotFound         a file cannot be read;
//   InvalidArgument  tls_cert holds no PEM certificate, tls_key no PEM private key, the key does
//                    not belong to the first certificate of tls_cert, or tls_client_ca holds no
//                    PEM certificate.
// REQUIRES: ValidateConfig(config) is OK (tls_cert and tls_key set together).
absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> ListenerCredentials(
    const bandit::server::v1::ServerConfig& config);

}  // namespace server

#endif  // SERVER_TLS_H_
