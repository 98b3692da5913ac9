//! `pedcast probe`: asks a running server's `/readyz` whether it is ready, for container health checks
//! (Docker's HEALTHCHECK, `podman healthcheck run`) in an image that has no curl. HTTP/1.1 over std's TcpStream,
//! through rustls when the server speaks TLS: a probe must not depend on the async runtime or the models.

use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, TcpStream};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// The address to probe for a server listening on `listen`: a wildcard address is reached on loopback.
pub fn loopback_for(listen: SocketAddr) -> SocketAddr {
    let ip = match listen.ip() {
        IpAddr::V4(ip) if ip.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(ip) if ip.is_unspecified() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        ip => ip,
    };
    SocketAddr::new(ip, listen.port())
}

/// What the server answered: its status code and body.
#[derive(Debug)]
pub struct Answer {
    pub status: u16,
    pub body: String,
}

/// `GET path` on `addr`, the whole exchange (connect, TLS handshake, send, answer) within `timeout`; over TLS
/// when `tls_cert` names the server's certificate chain (its first certificate is the one trusted).
pub fn get(addr: SocketAddr, path: &str, timeout: Duration, tls_cert: Option<&Path>) -> std::io::Result<Answer> {
    let deadline = std::time::Instant::now() + timeout;
    let left = || deadline.saturating_duration_since(std::time::Instant::now()).max(Duration::from_millis(1));
    let tcp = TcpStream::connect_timeout(&addr, timeout)?;
    let mut stream: Box<dyn Stream> = match tls_cert {
        None => Box::new(tcp),
        Some(cert) => Box::new(tls::connect(tcp, addr.ip(), cert)?),
    };
    stream.timeouts(Some(left()))?;
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nUser-Agent: pedcast-probe\r\nConnection: close\r\n\r\n")?;
    stream.flush()?;
    let mut raw = Vec::new();
    let mut chunk = [0u8; 4096];
    // A few KB at most (`/readyz` answers ~40 bytes); the cap keeps a wrong port from feeding us forever.
    while raw.len() < 64 * 1024 {
        stream.timeouts(Some(left()))?;
        match stream.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => raw.extend_from_slice(&chunk[..n]),
            // A server that closes its TLS connection without close_notify: the answer is complete all the same.
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof && !raw.is_empty() => break,
            Err(e) => return Err(e),
        }
    }
    parse(&raw).ok_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidData, "the answer is not HTTP/1.1"))
}

/// A connection the probe can read and write with timeouts, plain or TLS.
trait Stream: Read + Write {
    fn timeouts(&self, timeout: Option<Duration>) -> std::io::Result<()>;
}

impl Stream for TcpStream {
    fn timeouts(&self, timeout: Option<Duration>) -> std::io::Result<()> {
        self.set_read_timeout(timeout)?;
        self.set_write_timeout(timeout)
    }
}

mod tls {
    use super::*;
    use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
    use rustls::crypto::{verify_tls12_signature, verify_tls13_signature, CryptoProvider};
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
    use rustls::{ClientConnection, DigitallySignedStruct, SignatureScheme, StreamOwned};

    impl Stream for StreamOwned<ClientConnection, TcpStream> {
        fn timeouts(&self, timeout: Option<Duration>) -> std::io::Result<()> {
            self.sock.timeouts(timeout)
        }
    }

    fn invalid(what: String) -> std::io::Error {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, what)
    }

    /// TLS to `ip` on `tcp`, trusting the first certificate of the chain in `cert` (the server's own, as `serve`
    /// got it): a probe on loopback checks that the server it reaches is this one, not what names it holds.
    pub(super) fn connect(tcp: TcpStream, ip: IpAddr, cert: &Path) -> std::io::Result<StreamOwned<ClientConnection, TcpStream>> {
        let leaf = CertificateDer::pem_file_iter(cert)
            .map_err(|e| invalid(format!("cannot read {}: {e}", cert.display())))?
            .next()
            .ok_or_else(|| invalid(format!("{} holds no PEM certificate", cert.display())))?
            .map_err(|e| invalid(format!("cannot read {}: {e}", cert.display())))?;
        // ring, as the server's TLS (serve::conn::tls_acceptor says why).
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let mut config = rustls::ClientConfig::builder_with_provider(provider.clone())
            .with_safe_default_protocol_versions()
            .map_err(|e| invalid(e.to_string()))?
            .dangerous()
            .with_custom_certificate_verifier(Arc::new(Pinned { leaf, provider }))
            .with_no_client_auth();
        config.alpn_protocols = vec![b"http/1.1".to_vec()];
        let conn = ClientConnection::new(Arc::new(config), ServerName::IpAddress(ip.into())).map_err(|e| invalid(e.to_string()))?;
        Ok(StreamOwned::new(conn, tcp))
    }

    /// Accepts exactly one certificate, and checks the handshake's signatures with it as any client would.
    #[derive(Debug)]
    struct Pinned {
        leaf: CertificateDer<'static>,
        provider: Arc<CryptoProvider>,
    }

    impl ServerCertVerifier for Pinned {
        fn verify_server_cert(
            &self,
            end_entity: &CertificateDer<'_>,
            _intermediates: &[CertificateDer<'_>],
            _server_name: &ServerName<'_>,
            _ocsp: &[u8],
            _now: UnixTime,
        ) -> Result<ServerCertVerified, rustls::Error> {
            if end_entity.as_ref() == self.leaf.as_ref() {
                Ok(ServerCertVerified::assertion())
            } else {
                Err(rustls::Error::General("the server's certificate is not the one in --tls-cert".into()))
            }
        }

        fn verify_tls12_signature(
            &self,
            message: &[u8],
            cert: &CertificateDer<'_>,
            dss: &DigitallySignedStruct,
        ) -> Result<HandshakeSignatureValid, rustls::Error> {
            verify_tls12_signature(message, cert, dss, &self.provider.signature_verification_algorithms)
        }

        fn verify_tls13_signature(
            &self,
            message: &[u8],
            cert: &CertificateDer<'_>,
            dss: &DigitallySignedStruct,
        ) -> Result<HandshakeSignatureValid, rustls::Error> {
            verify_tls13_signature(message, cert, dss, &self.provider.signature_verification_algorithms)
        }

        fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
            self.provider.signature_verification_algorithms.supported_schemes()
        }
    }
}

fn parse(raw: &[u8]) -> Option<Answer> {
    let text = String::from_utf8_lossy(raw);
    let (head, body) = text.split_once("\r\n\r\n")?;
    let status = head.lines().next()?.strip_prefix("HTTP/1.")?.get(2..)?.split_whitespace().next()?.parse().ok()?;
    Some(Answer { status, body: body.trim().to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wildcard_listen_addresses_are_probed_on_loopback() {
        assert_eq!(loopback_for("0.0.0.0:8080".parse().unwrap()), "127.0.0.1:8080".parse().unwrap());
        assert_eq!(loopback_for("[::]:8080".parse().unwrap()), "[::1]:8080".parse().unwrap());
        assert_eq!(loopback_for("10.1.2.3:9000".parse().unwrap()), "10.1.2.3:9000".parse().unwrap());
    }

    #[test]
    fn answers_are_parsed_and_junk_is_not() {
        let a = parse(b"HTTP/1.1 503 Service Unavailable\r\ncontent-length: 2\r\n\r\n{}").unwrap();
        assert_eq!((a.status, a.body.as_str()), (503, "{}"));
        assert!(parse(b"SSH-2.0-OpenSSH_9.2\r\n").is_none());
        assert!(parse(b"\x00\x00\x12\x04\x00\x00\x00\x00\x00").is_none());
    }
}
