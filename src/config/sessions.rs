//! The bounds of gRPC sessions (`predict::session`): `pedcast serve --max-sessions`, `--session-*`.

use std::time::Duration;

use crate::predict::SessionLimits;

#[derive(Debug, Clone, clap::Args)]
pub struct SessionArgs {
    /// gRPC sessions open at once; more are refused RESOURCE_EXHAUSTED. Counted apart from --max-in-flight, which
    /// counts each forecast a session asks.
    #[arg(long, env = "PEDCAST_MAX_SESSIONS", default_value_t = SessionLimits::DEFAULT.max_sessions)]
    pub max_sessions: usize,
    /// Scenes one session holds at once; a new scene beyond is refused `too_many_session_scenes`.
    #[arg(long, env = "PEDCAST_SESSION_MAX_SCENES", default_value_t = SessionLimits::DEFAULT.max_scenes)]
    pub session_max_scenes: usize,
    /// History one session holds, in bytes (the agents' structures and the text of their ids and types), with its
    /// online-scoring buffers (the samples of forecasts waiting for their horizon); a frame beyond is refused
    /// `session_memory_exceeded`.
    #[arg(long, env = "PEDCAST_SESSION_MAX_BYTES", default_value_t = SessionLimits::DEFAULT.max_bytes)]
    pub session_max_bytes: usize,
    /// A scene without a frame for this long is ended, and a session that receives nothing for this long ends
    /// (`session_idle`), in seconds.
    #[arg(long, env = "PEDCAST_SESSION_IDLE_TIMEOUT_S", default_value_t = SessionLimits::DEFAULT.idle_timeout.as_secs())]
    pub session_idle_timeout_s: u64,
    /// A session ends at this age (`session_expired`), in seconds, so that long runs spread over new replicas;
    /// the client resumes with a new session.
    #[arg(long, env = "PEDCAST_SESSION_MAX_LIFETIME_S", default_value_t = SessionLimits::DEFAULT.max_lifetime.as_secs())]
    pub session_max_lifetime_s: u64,
}

impl SessionArgs {
    pub fn limits(&self) -> SessionLimits {
        SessionLimits {
            max_sessions: self.max_sessions,
            max_scenes: self.session_max_scenes.max(1),
            max_bytes: self.session_max_bytes,
            idle_timeout: Duration::from_secs(self.session_idle_timeout_s.max(1)),
            max_lifetime: Duration::from_secs(self.session_max_lifetime_s.max(1)),
        }
    }
}
