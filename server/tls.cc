#include "server/tls.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/x509.h>

#include <algorithm>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <grpcpp/security/tls_certificate_provider.h>
#include <grpcpp/security/tls_credentials_options.h>

namespace cathplan::server {
namespace {

namespace fs = std::filesystem;

// The provider's polling interval (s): the longest a reload waits to reach new handshakes.
constexpr unsigned kRefreshSeconds = 1;

struct BioFree {
  void operator()(BIO* b) const { BIO_free(b); }
};
struct X509Free {
  void operator()(X509* x) const { X509_free(x); }
};
struct KeyFree {
  void operator()(EVP_PKEY* k) const { EVP_PKEY_free(k); }
};
using Bio = std::unique_ptr<BIO, BioFree>;
using Cert = std::unique_ptr<X509, X509Free>;
using Key = std::unique_ptr<EVP_PKEY, KeyFree>;

bool ReadFile(const std::string& path, std::string* text) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return false;
  std::ostringstream s;
  s << in.rdbuf();
  *text = s.str();
  return static_cast<bool>(in) || in.eof();
}

Bio MemoryBio(const std::string& text) { return Bio(BIO_new_mem_buf(text.data(), static_cast<int>(text.size()))); }

std::string BioText(BIO* bio) {
  char* data = nullptr;
  const long n = BIO_get_mem_data(bio, &data);
  return n > 0 ? std::string(data, static_cast<size_t>(n)) : std::string();
}

std::string Subject(X509* cert) {
  Bio out(BIO_new(BIO_s_mem()));
  X509_NAME_print_ex(out.get(), X509_get_subject_name(cert), 0, XN_FLAG_ONELINE);
  return BioText(out.get());
}

std::string Time(const ASN1_TIME* t) {
  Bio out(BIO_new(BIO_s_mem()));
  ASN1_TIME_print(out.get(), t);
  return BioText(out.get());
}

// The certificates of a PEM text, in order (none when it holds none).
std::vector<Cert> Certificates(const std::string& pem) {
  std::vector<Cert> certs;
  Bio bio = MemoryBio(pem);
  while (X509* x = PEM_read_bio_X509(bio.get(), nullptr, nullptr, nullptr)) certs.emplace_back(x);
  ERR_clear_error();  // the end of the text reads as an error
  return certs;
}

// A password callback that supplies none: an encrypted key fails to load.
int NoPassword(char*, int, int, void*) { return 0; }

bool WriteFile(const fs::path& path, const std::string& text, mode_t mode, long long mtime) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, mode);
  if (fd < 0) return false;
  size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
    if (n <= 0) {
      ::close(fd);
      return false;
    }
    done += static_cast<size_t>(n);
  }
  const struct timespec times[2] = {{static_cast<time_t>(mtime), 0}, {static_cast<time_t>(mtime), 0}};
  const bool ok = ::futimens(fd, times) == 0;
  return ::close(fd) == 0 && ok;
}

}  // namespace

bool ReadTlsFiles(const std::string& cert_file, const std::string& key_file, const std::string& client_ca_file,
                  TlsPem* pem, std::string* error) {
  if (!ReadFile(cert_file, &pem->cert)) {
    *error = "--tls-cert " + cert_file + ": cannot read the file";
    return false;
  }
  if (!ReadFile(key_file, &pem->key)) {
    *error = "--tls-key " + key_file + ": cannot read the file";
    return false;
  }
  pem->client_ca.clear();
  if (!client_ca_file.empty() && !ReadFile(client_ca_file, &pem->client_ca)) {
    *error = "--tls-client-ca " + client_ca_file + ": cannot read the file";
    return false;
  }
  return true;
}

bool CheckTlsPem(const TlsPem& pem, const std::string& cert_file, const std::string& key_file,
                 const std::string& client_ca_file, CertificateSummary* summary, std::string* error) {
  std::vector<Cert> chain = Certificates(pem.cert);
  if (chain.empty()) {
    *error = "--tls-cert " + cert_file + ": no PEM certificate in the file";
    return false;
  }
  X509* leaf = chain.front().get();
  if (X509_cmp_current_time(X509_get0_notAfter(leaf)) <= 0) {
    *error = "--tls-cert " + cert_file + ": the certificate expired (" + Time(X509_get0_notAfter(leaf)) + ")";
    return false;
  }
  if (X509_cmp_current_time(X509_get0_notBefore(leaf)) >= 0) {
    *error = "--tls-cert " + cert_file + ": the certificate is not valid before " + Time(X509_get0_notBefore(leaf));
    return false;
  }
  Bio key_bio = MemoryBio(pem.key);
  Key key(PEM_read_bio_PrivateKey(key_bio.get(), nullptr, NoPassword, nullptr));
  ERR_clear_error();
  if (!key) {
    *error = "--tls-key " + key_file + ": no PEM private key in the file (or it is encrypted: give it unencrypted)";
    return false;
  }
  if (X509_check_private_key(leaf, key.get()) != 1) {
    ERR_clear_error();
    *error = "--tls-key " + key_file + " is not the key of --tls-cert " + cert_file;
    return false;
  }
  if (!client_ca_file.empty() && Certificates(pem.client_ca).empty()) {
    *error = "--tls-client-ca " + client_ca_file + ": no PEM certificate in the file";
    return false;
  }
  summary->subject = Subject(leaf);
  summary->not_after = Time(X509_get0_notAfter(leaf));
  return true;
}

bool CheckTlsFiles(const std::string& cert_file, const std::string& key_file, const std::string& client_ca_file,
                   CertificateSummary* summary, std::string* error) {
  TlsPem pem;
  return ReadTlsFiles(cert_file, key_file, client_ca_file, &pem, error) &&
         CheckTlsPem(pem, cert_file, key_file, client_ca_file, summary, error);
}

std::unique_ptr<TlsFiles> TlsFiles::Create(const std::string& cert_file, const std::string& key_file,
                                           const std::string& client_ca_file, std::string* error) {
  std::unique_ptr<TlsFiles> t(new TlsFiles);
  t->cert_file_ = cert_file;
  t->key_file_ = key_file;
  t->client_ca_file_ = client_ca_file;
  const char* tmp = std::getenv("TMPDIR");
  std::string templ = std::string(tmp && *tmp ? tmp : "/tmp") + "/cathplan-tls-XXXXXX";
  if (::mkdtemp(templ.data()) == nullptr) {  // mode 0700
    *error = "cannot make a private directory for the TLS files under " + fs::path(templ).parent_path().string();
    return nullptr;
  }
  t->dir_ = templ;
  std::lock_guard<std::mutex> lock(t->mu_);
  if (!t->Snapshot(error)) return nullptr;  // the destructor removes the directory
  return t;
}

TlsFiles::~TlsFiles() {
  std::error_code ec;
  if (!dir_.empty()) fs::remove_all(dir_, ec);
}

bool TlsFiles::Snapshot(std::string* error) {
  // Read once, check what was read, and write exactly that.
  TlsPem pem;
  CertificateSummary summary;
  if (!ReadTlsFiles(cert_file_, key_file_, client_ca_file_, &pem, error) ||
      !CheckTlsPem(pem, cert_file_, key_file_, client_ca_file_, &summary, error)) {
    return false;
  }
  const fs::path gen = fs::path(dir_) / ("gen-" + std::to_string(generation_ + 1));
  const long long mtime = std::max<long long>(static_cast<long long>(std::time(nullptr)), last_mtime_ + 1);
  std::error_code ec;
  fs::create_directory(gen, ec);
  if (ec || !WriteFile(gen / "cert.pem", pem.cert, 0600, mtime) || !WriteFile(gen / "key.pem", pem.key, 0600, mtime) ||
      (mutual() && !WriteFile(gen / "ca.pem", pem.client_ca, 0600, mtime))) {
    *error = "cannot write the TLS snapshot in " + dir_;
    fs::remove_all(gen, ec);
    return false;
  }
  // Swap `current` atomically: a new link, renamed over the old one.
  const fs::path link = fs::path(dir_) / "current", tmp_link = fs::path(dir_) / "current.tmp";
  fs::remove(tmp_link, ec);
  fs::create_directory_symlink(gen.filename(), tmp_link, ec);
  if (!ec) fs::rename(tmp_link, link, ec);
  if (ec) {
    *error = "cannot switch the TLS snapshot in " + dir_ + ": " + ec.message();
    fs::remove_all(gen, ec);
    return false;
  }
  // The generation before the previous one is no longer read by anyone.
  if (generation_ >= 1) fs::remove_all(fs::path(dir_) / ("gen-" + std::to_string(generation_ - 1)), ec);
  ++generation_;
  last_mtime_ = mtime;
  summary_ = summary;
  return true;
}

std::shared_ptr<grpc::ServerCredentials> TlsFiles::Credentials() {
  const std::string current = dir_ + "/current/";
  std::shared_ptr<grpc::experimental::CertificateProviderInterface>& provider = provider_;
  if (mutual()) {
    provider = std::make_shared<grpc::experimental::FileWatcherCertificateProvider>(
        current + "key.pem", current + "cert.pem", current + "ca.pem", kRefreshSeconds);
  } else {
    provider = std::make_shared<grpc::experimental::FileWatcherCertificateProvider>(
        current + "key.pem", current + "cert.pem", kRefreshSeconds);
  }
  grpc::experimental::TlsServerCredentialsOptions options(provider);
  options.watch_identity_key_cert_pairs();
  if (mutual()) {
    options.watch_root_certs();
    options.set_cert_request_type(GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY);
  } else {
    options.set_cert_request_type(GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE);
  }
  return grpc::experimental::TlsServerCredentials(options);
}

bool TlsFiles::Reload(std::string* error) {
  std::lock_guard<std::mutex> lock(mu_);
  return Snapshot(error);
}

CertificateSummary TlsFiles::summary() const {
  std::lock_guard<std::mutex> lock(mu_);
  return summary_;
}

}  // namespace cathplan::server
