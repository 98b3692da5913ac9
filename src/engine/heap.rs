//! How the process's heap serves ONNX Runtime's tensors (glibc only; elsewhere these do nothing). Sessions run
//! without ONNX Runtime's arena, so every run's intermediates come from malloc: small ones are reused from the
//! heap, large ones (a crowded scene's pairwise tensors, tens of MB) are mappings of their own, on huge pages, and
//! go back to the system when freed, so that memory returns after a large scene (docs/operations.md, "Memory").

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

/// The glibc tunable that makes malloc ask for transparent huge pages (`madvise(MADV_HUGEPAGE)`) for its
/// mappings and heap.
const HUGE_PAGES_TUNABLE: &str = "glibc.malloc.hugetlb";

/// Environment variable that keeps `reexec_with_huge_pages` from running (the process runs as started).
pub const NO_HUGE_PAGES_ENV: &str = "PEDCAST_NO_HUGE_PAGES";

/// Starts the process again, once, with `glibc.malloc.hugetlb=1` added to `GLIBC_TUNABLES`, where the kernel gives
/// transparent huge pages only to memory that asks (`madvise`, the common default) and nobody chose otherwise.
/// Why: a crowded scene's tensors are fresh mappings on every run, and faulting them in 4 KiB at a time cost a
/// fifth of its CPU: with huge pages a crowded load took 0.80× the CPU per answer (31 instead of 23 answers a
/// second), typical scenes and memory unchanged (`scripts/bench/heap.sh`, bench/heap.md). glibc reads tunables
/// only at start, and `mallopt` has no such parameter, hence the exec; it keeps the PID, the arguments, the
/// environment and the open files. Only for the commands that run models; must run before any thread starts.
/// Returns if nothing is to be done or the exec fails.
pub fn reexec_with_huge_pages() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        use std::os::unix::process::CommandExt;
        let tunables = std::env::var("GLIBC_TUNABLES").unwrap_or_default();
        if tunables.contains(HUGE_PAGES_TUNABLE) || std::env::var_os(NO_HUGE_PAGES_ENV).is_some() {
            return;
        }
        // Only the commands that run models (not `probe`, a container's health check every few seconds).
        if !std::env::args_os().any(|a| a == "serve" || a == "predict" || a == "eval") {
            return;
        }
        // "always" gives huge pages without asking, "never" never does: only under "madvise" does asking help.
        let mode = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled").unwrap_or_default();
        if !mode.contains("[madvise]") {
            return;
        }
        let tunables = if tunables.is_empty() { format!("{HUGE_PAGES_TUNABLE}=1") } else { format!("{tunables}:{HUGE_PAGES_TUNABLE}=1") };
        let mut args = std::env::args_os();
        let arg0 = args.next().unwrap_or_else(|| "pedcast".into());
        let error = std::process::Command::new("/proc/self/exe").arg0(arg0).args(args).env("GLIBC_TUNABLES", tunables).exec();
        eprintln!("pedcast: cannot restart with huge pages for large tensors ({error}); running without them");
    }
}

/// glibc serves a freed large block again from its heap, and raises its mmap threshold each time one is freed,
/// so after one large scene the tensors of every later one come from a heap that never shrinks (RSS stayed at
/// the peak). A fixed threshold keeps every block above it in its own mapping, returned to the system on free;
/// but a threshold as low as 256 KiB made every intermediate tensor of a batched or crowded run a fresh mapping,
/// zeroed page by page: batched LSTM runs cost 1.3 to 1.6× the CPU per scene of single ones. So blocks up to 4 MiB
/// (a batch of typical scenes' tensors) come from the heap, reused run after run, and a trimmer hands the heap's
/// free pages back once the runs stop (`trim_when_idle`); larger ones keep their own mappings (faulted in as huge
/// pages, `reexec_with_huge_pages`). At 64 MiB a crowded load left RSS at 640 MB that the trimmer did not get
/// back (bench/heap-64mib.md); fewer glibc arenas (`M_ARENA_MAX` 2, so that the reused blocks would not multiply
/// by threads) got RSS back but made typical scenes costlier (arena lock contention), in a one-off build that
/// skipped these calls.
pub fn return_large_blocks_to_the_system() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it is called before any session exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 4 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 4 << 20);
    }
    std::thread::Builder::new().name("pedcast-trim".into()).spawn(trim_when_idle).expect("spawn the heap trimmer");
    let tunables = std::env::var("GLIBC_TUNABLES").unwrap_or_default();
    let huge_pages = tunables.split(':').any(|t| t == format!("{HUGE_PAGES_TUNABLE}=1"));
    tracing::info!(huge_pages, glibc_tunables = %tunables, "heap: blocks over 4 MiB in mappings of their own, returned on free");
}

/// Runs started, and running now, over all sessions: what the trimmer watches.
static RUNS: AtomicU64 = AtomicU64::new(0);
static RUNNING: AtomicUsize = AtomicUsize::new(0);

/// Held while a session runs.
pub struct Running(());

impl Running {
    pub fn start() -> Running {
        RUNS.fetch_add(1, Ordering::Relaxed);
        RUNNING.fetch_add(1, Ordering::Relaxed);
        Running(())
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        RUNNING.fetch_sub(1, Ordering::Relaxed);
    }
}

/// Once a second: if runs happened since the last look and none is running now, `malloc_trim` returns the free
/// pages of every glibc arena to the system. Under steady load the heap keeps its working set; after it, RSS
/// falls back within about a second.
fn trim_when_idle() {
    let mut seen = 0;
    loop {
        std::thread::sleep(std::time::Duration::from_secs(1));
        let runs = RUNS.load(Ordering::Relaxed);
        if runs != seen && RUNNING.load(Ordering::Relaxed) == 0 {
            seen = runs;
            #[cfg(all(target_os = "linux", target_env = "gnu"))]
            // SAFETY: malloc_trim only releases free memory of the allocator's own arenas.
            unsafe {
                libc::malloc_trim(0);
            }
        }
    }
}
