//! The process's pool of compute threads (rayon's global pool, which reconstruction and
//! rendering split their work over): named `compute-N`, and on Linux each held to one CPU
//! of those the process may run on, when there are no more workers than CPUs.
//!
//! Why held: live, the pipeline works for a few milliseconds and then waits for the next
//! frame. While both CPUs idle, the kernel, waking the second worker for a frame's work,
//! can queue it on the CPU the first is already busy on; it then starts ~2 ms late and
//! the two share one CPU meanwhile. Measured (W2 backward mapping, 2 threads, 28 ms slept
//! before each frame as a 30 frames/s stream does): the second worker's first slab
//! started 2.05-2.17 ms after the first's, and a frame took 6.8-6.9 ms; held, 0.03 ms
//! and 4.5-5.3 ms (3.3 ms back to back either way). `ECHO3D_PIN=0` leaves the workers
//! free.
//!
//! [`Awake`] keeps the workers busy while a stream's next frame is due, so that their CPUs
//! do not idle between frames (`ECHO3D_KEEP_AWAKE=0` lets them).

/// How the pool was set up, for the log.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ComputePool {
    /// Worker threads.
    pub threads: usize,
    /// The CPU each worker is held to (empty: none are held).
    pub cpus: Vec<usize>,
}

/// The CPUs to hold `threads` workers to, one each in order, from the `allowed` CPUs
/// (ascending); `None` when there are more workers than CPUs (held, some would share a
/// CPU for good) or no workers.
pub fn pin_plan(allowed: &[usize], threads: usize) -> Option<Vec<usize>> {
    (threads > 0 && threads <= allowed.len()).then(|| allowed[..threads].to_vec())
}

/// Whether `ECHO3D_PIN` (its value `value`) leaves the workers free: `0`, `off`, `no` or
/// `false`.
pub fn pin_disabled(value: Option<&str>) -> bool {
    switched_off(value)
}

/// Whether a switch's value is `0`, `off`, `no` or `false`.
fn switched_off(value: Option<&str>) -> bool {
    value.is_some_and(|v| matches!(v.trim().to_ascii_lowercase().as_str(), "0" | "off" | "no" | "false"))
}

/// The CPUs this process may run on (ascending); empty where that cannot be told.
pub fn allowed_cpus() -> Vec<usize> {
    #[cfg(target_os = "linux")]
    {
        use nix::sched::{sched_getaffinity, CpuSet};
        use nix::unistd::Pid;
        match sched_getaffinity(Pid::from_raw(0)) {
            Ok(set) => (0..CpuSet::count()).filter(|&c| set.is_set(c).unwrap_or(false)).collect(),
            Err(e) => {
                tracing::warn!("reading this process's CPUs: {e}");
                Vec::new()
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    Vec::new()
}

/// Holds the calling thread to `cpu`; an error where the system refuses (or off Linux).
pub fn hold_to_cpu(cpu: usize) -> Result<(), String> {
    #[cfg(target_os = "linux")]
    {
        use nix::sched::{sched_setaffinity, CpuSet};
        use nix::unistd::Pid;
        let mut set = CpuSet::new();
        set.set(cpu).map_err(|e| format!("CPU {cpu}: {e}"))?;
        sched_setaffinity(Pid::from_raw(0), &set).map_err(|e| format!("CPU {cpu}: {e}"))
    }
    #[cfg(not(target_os = "linux"))]
    Err(format!("CPU {cpu}: holding a thread to a CPU is done on Linux only"))
}

/// Rayon's default number of workers: `RAYON_NUM_THREADS` when it is a positive number,
/// else one per CPU the process may run on.
fn default_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// A pool builder of `threads` workers (0: rayon's default, `RAYON_NUM_THREADS` or one per
/// CPU) named `compute-N`, each held to its CPU of [`pin_plan`] unless `pin` is false; and
/// the CPUs it holds them to.
pub fn builder(threads: usize, pin: bool) -> (rayon::ThreadPoolBuilder, Vec<usize>) {
    let threads = if threads == 0 { default_threads() } else { threads };
    let cpus = if pin { pin_plan(&allowed_cpus(), threads).unwrap_or_default() } else { Vec::new() };
    let plan = cpus.clone();
    let b = rayon::ThreadPoolBuilder::new().num_threads(threads).thread_name(|i| format!("compute-{i}")).start_handler(
        move |i| {
            if let Some(&cpu) = plan.get(i) {
                if let Err(e) = hold_to_cpu(cpu) {
                    tracing::warn!("compute thread {i} left free: {e}");
                }
            }
        },
    );
    (b, cpus)
}

/// Makes rayon's global pool as [`builder`] does, with the default number of workers,
/// held unless `ECHO3D_PIN` says not to. Call once, before any parallel work (an error
/// once the global pool exists).
pub fn init_global() -> Result<ComputePool, rayon::ThreadPoolBuildError> {
    let pin = !pin_disabled(std::env::var("ECHO3D_PIN").ok().as_deref());
    let (b, cpus) = builder(0, pin);
    b.build_global()?;
    let pool = ComputePool { threads: rayon::current_num_threads(), cpus };
    tracing::debug!("compute pool: {} threads, held to CPUs {:?}", pool.threads, pool.cpus);
    Ok(pool)
}

/// The compute workers kept busy while the pipeline waits for its next frame: each
/// worker of the global pool runs a loop that yields its CPU to any other thread that can
/// run and returns when this is dropped, or after `max`. Live, a CPU left idle for the
/// pause between frames comes back with its caches cold (the hypervisor here, a deep
/// sleep state on bare metal), and the next frame's work runs ~1.4x slower; see
/// docs/performance.md, "Live pipeline". `None` when `ECHO3D_KEEP_AWAKE` says not to.
pub struct Awake {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

/// Turns of `pause` between two offers of the CPU in [`Awake`]'s loops.
const SPINS_PER_YIELD: usize = 1_000;

impl Awake {
    /// Starts the loops (on the current pool: the global one outside `install`) for at
    /// most `max`; `None` when `ECHO3D_KEEP_AWAKE` is `0`, `off`, `no` or `false`.
    pub fn begin(max: std::time::Duration) -> Option<Awake> {
        if switched_off(std::env::var("ECHO3D_KEEP_AWAKE").ok().as_deref()) {
            return None;
        }
        Some(Self::begin_with(max, |_| {}))
    }

    /// [`Awake::begin`] whatever the switch says; each worker's loop calls `ended(true)`
    /// when it ends because this was dropped, `ended(false)` when `max` passed.
    fn begin_with(max: std::time::Duration, ended: impl Fn(bool) + Send + Sync + 'static) -> Awake {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        rayon::spawn_broadcast(move |_| {
            let t0 = std::time::Instant::now();
            while !flag.load(Ordering::Acquire) && t0.elapsed() < max {
                // A few microseconds of `pause`, then the CPU offered to any other thread
                // (one system call in ~1,000 turns, not one a turn).
                for _ in 0..SPINS_PER_YIELD {
                    if flag.load(Ordering::Relaxed) {
                        break;
                    }
                    std::hint::spin_loop();
                }
                std::thread::yield_now();
            }
            ended(flag.load(Ordering::Acquire));
        });
        Awake { stop }
    }
}

impl Drop for Awake {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every worker of the pool runs the loop, and dropping the handle ends each loop
    /// (long before its hour).
    #[test]
    fn awake_workers_loop_until_the_handle_is_dropped() {
        let (pool, _) = builder(2, false);
        let pool = pool.build().expect("pool");
        let (tx, rx) = crossbeam_channel::bounded(2);
        let awake = pool.install(|| {
            Awake::begin_with(std::time::Duration::from_secs(3600), move |stopped| {
                let _ = tx.send((rayon::current_thread_index(), stopped));
            })
        });
        // No loop has ended on its own.
        assert!(rx.is_empty());
        drop(awake);
        let mut ended: Vec<_> = (0..2)
            .map(|_| rx.recv_timeout(std::time::Duration::from_secs(60)).expect("a loop ended when dropped"))
            .collect();
        ended.sort();
        assert_eq!(ended, vec![(Some(0), true), (Some(1), true)]);
        // The pool takes work again.
        assert_eq!(pool.broadcast(|c| c.index()), vec![0, 1]);
        assert!(
            switched_off(Some("0")) && switched_off(Some(" Off ")) && !switched_off(Some("1")) && !switched_off(None)
        );
    }

    #[test]
    fn workers_take_the_first_cpus_unless_there_are_more_workers_than_cpus() {
        assert_eq!(pin_plan(&[0, 1], 2), Some(vec![0, 1]));
        assert_eq!(pin_plan(&[2, 5, 7], 2), Some(vec![2, 5]));
        assert_eq!(pin_plan(&[0, 1], 3), None);
        assert_eq!(pin_plan(&[0, 1], 0), None);
        assert_eq!(pin_plan(&[], 1), None);
    }

    #[test]
    fn the_environment_turns_holding_off() {
        for v in ["0", "off", "OFF", " no ", "false"] {
            assert!(pin_disabled(Some(v)), "{v}");
        }
        for v in [None, Some("1"), Some("on"), Some("")] {
            assert!(!pin_disabled(v), "{v:?}");
        }
    }

    /// A pool made by [`builder`] holds each worker to its one CPU and names it.
    #[cfg(target_os = "linux")]
    #[test]
    fn each_worker_runs_on_its_cpu_alone() {
        let allowed = allowed_cpus();
        assert!(!allowed.is_empty(), "this process runs on some CPU");
        let threads = allowed.len().min(2);
        let (b, cpus) = builder(threads, true);
        assert_eq!(cpus, allowed[..threads]);
        let pool = b.build().expect("pool");
        let seen = pool.broadcast(|ctx| {
            let name = std::thread::current().name().map(str::to_owned);
            (ctx.index(), name, allowed_cpus())
        });
        for (i, name, cpus_now) in seen {
            assert_eq!(name.as_deref(), Some(format!("compute-{i}").as_str()));
            assert_eq!(cpus_now, vec![cpus[i]], "worker {i}");
        }
        // Left free, a worker may run on every CPU the process may.
        let (b, cpus) = builder(1, false);
        assert!(cpus.is_empty());
        let free = b.build().expect("pool").install(allowed_cpus);
        assert_eq!(free, allowed);
    }
}
