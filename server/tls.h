// The server's TLS (interfaces.md § Security): --tls-cert and --tls-key (PEM), and
// --tls-client-ca (PEM) for mutual TLS, with gRPC's own TLS credentials.
//
// The files are checked before gRPC sees them (each parses; the key is the certificate's;
// the certificate is valid now; the CA file holds a certificate), so that a mistake is an
// error naming the file rather than failed handshakes. Reload() checks them again and, only
// if they pass, hands them to new handshakes; connections and streams already open keep
// theirs (a TLS session keeps the keys it was made with).
//
// How reloading works with gRPC 1.51: grpc::experimental::FileWatcherCertificateProvider
// re-reads its files every second, but from fixed paths, two files read one after the
// other, and a file that fails to read clears the credentials. So it watches a private
// snapshot (a 0700 directory under $TMPDIR): `current/` is a symbolic link to one
// generation of copies of the checked files, swapped atomically by Reload(); every
// generation's files carry their own modification time, so that the provider's
// before-and-after time check sees a swap in the middle of its reading and reads again.
// New handshakes see a reload within the provider's interval (1 s).
#pragma once

#include <memory>
#include <mutex>
#include <string>

#include <grpcpp/security/server_credentials.h>
#include <grpcpp/security/tls_certificate_provider.h>

namespace cathplan::server {

/// What a certificate says, for the log: subject, expiry.
struct CertificateSummary {
  std::string subject;
  std::string not_after;
};

/// The PEM texts of --tls-cert, --tls-key and --tls-client-ca (empty without one).
struct TlsPem {
  std::string cert, key, client_ca;
};

/// Reads the files; false naming the flag and the file that cannot be read.
bool ReadTlsFiles(const std::string& cert_file, const std::string& key_file, const std::string& client_ca_file,
                  TlsPem* pem, std::string* error);

/// Checks PEM texts read from those files (named in the messages); see CheckTlsFiles.
bool CheckTlsPem(const TlsPem& pem, const std::string& cert_file, const std::string& key_file,
                 const std::string& client_ca_file, CertificateSummary* summary, std::string* error);

/// Checks one set of files (PEM): the certificate chain parses, its first certificate is
/// valid now, the key parses and is that certificate's; the client CA (when not empty)
/// holds at least one certificate. False with the flag, the file and the reason in *error.
bool CheckTlsFiles(const std::string& cert_file, const std::string& key_file, const std::string& client_ca_file,
                   CertificateSummary* summary, std::string* error);

class TlsFiles {
 public:
  /// Checks the files and snapshots them. Null with the reason in *error.
  static std::unique_ptr<TlsFiles> Create(const std::string& cert_file, const std::string& key_file,
                                          const std::string& client_ca_file, std::string* error);
  ~TlsFiles();  // removes the snapshot
  TlsFiles(const TlsFiles&) = delete;
  TlsFiles& operator=(const TlsFiles&) = delete;

  /// gRPC's TLS server credentials on the snapshot; with a client CA, a client must show a
  /// certificate that it signed. Call once; the TlsFiles must outlive the server.
  std::shared_ptr<grpc::ServerCredentials> Credentials();

  /// Re-reads the files (SIGHUP). False with the reason in *error, the credentials in use
  /// unchanged.
  bool Reload(std::string* error);

  CertificateSummary summary() const;
  bool mutual() const { return !client_ca_file_.empty(); }

 private:
  TlsFiles() = default;
  bool Snapshot(std::string* error);  // under mu_

  std::string cert_file_, key_file_, client_ca_file_;
  std::string dir_;  // the snapshot
  std::shared_ptr<grpc::experimental::CertificateProviderInterface> provider_;
  mutable std::mutex mu_;
  int generation_ = 0;
  long long last_mtime_ = 0;
  CertificateSummary summary_;
};

}  // namespace cathplan::server
