//! Which SIMD path the hand-written kernels (GEMM, exp, the agent and CGRPA kernels)
//! take: the widest the CPU has, detected once, or a narrower one named by
//! `CLMARL_SIMD` (portable, avx2, avx512), so that one machine can time and test every
//! path a user's CPU might take.

use std::sync::OnceLock;

/// A kernel path, narrowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Simd {
    /// Plain Rust that LLVM vectorises for the build's baseline target.
    Portable,
    /// AVX2 with FMA (most x86-64 CPUs since 2013-2015; AMD EPYC, Intel client parts).
    Avx2,
    /// AVX-512F (Intel Xeon since Skylake-SP, AMD Zen 4 and later).
    Avx512,
}

impl Simd {
    pub const ALL: [Simd; 3] = [Simd::Portable, Simd::Avx2, Simd::Avx512];

    /// The widest path this CPU runs.
    pub fn detected() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f")
                && std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("fma")
            {
                return Simd::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                return Simd::Avx2;
            }
        }
        Simd::Portable
    }

    /// Whether this CPU can run the path.
    pub fn available(self) -> bool {
        self <= Simd::detected()
    }

    pub fn name(self) -> &'static str {
        match self {
            Simd::Portable => "portable",
            Simd::Avx2 => "avx2",
            Simd::Avx512 => "avx512",
        }
    }
}

impl std::fmt::Display for Simd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Simd {
    type Err = String;
    fn from_str(s: &str) -> Result<Simd, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "portable" | "none" => Ok(Simd::Portable),
            "avx2" => Ok(Simd::Avx2),
            "avx512" | "avx-512" => Ok(Simd::Avx512),
            other => Err(format!("CLMARL_SIMD={other}: use portable, avx2 or avx512")),
        }
    }
}

/// The path to take given what was asked (`CLMARL_SIMD`) and what the CPU has: never
/// wider than the CPU (a request above it is refused with a note).
pub fn choose(asked: Option<&str>, detected: Simd) -> (Simd, Option<String>) {
    match asked.map(str::parse::<Simd>) {
        None => (detected, None),
        Some(Err(e)) => (detected, Some(format!("{e}; using {detected}"))),
        Some(Ok(s)) if s > detected => (
            detected,
            Some(format!(
                "CLMARL_SIMD={s} asks for more than this CPU has; using {detected}"
            )),
        ),
        Some(Ok(s)) => (s, None),
    }
}

thread_local! {
    static ON_THIS_THREAD: std::cell::Cell<Option<Simd>> = const { std::cell::Cell::new(None) };
}

/// The path the kernels take on this thread: `with`'s, else the process's.
pub fn active() -> Simd {
    ON_THIS_THREAD.with(|o| o.get()).unwrap_or_else(process)
}

/// Run `f` with the kernels on `level` on this thread (tests of every path, benchmarks).
///
/// # Panics
/// If this CPU cannot run `level`.
pub fn with<R>(level: Simd, f: impl FnOnce() -> R) -> R {
    assert!(
        level.available(),
        "this CPU ({}) cannot run the {level} path",
        Simd::detected()
    );
    let before = ON_THIS_THREAD.with(|o| o.replace(Some(level)));
    let out = f();
    ON_THIS_THREAD.with(|o| o.set(before));
    out
}

/// The paths this CPU runs, narrowest first (what the tests iterate over).
pub fn available() -> impl Iterator<Item = Simd> {
    Simd::ALL.into_iter().filter(|s| s.available())
}

/// The process's path: the CPU's widest, or `CLMARL_SIMD`'s narrower one.
pub fn process() -> Simd {
    static ACTIVE: OnceLock<Simd> = OnceLock::new();
    *ACTIVE.get_or_init(|| {
        let asked = std::env::var("CLMARL_SIMD").ok();
        let (s, note) = choose(asked.as_deref(), Simd::detected());
        if let Some(n) = note {
            eprintln!("warning: {n}");
        }
        s
    })
}

/// Whether the fused kernels beat libtorch's composed ops on this path. Measured with
/// `clmarl bench learner --compare` on one machine (docs/training.md, "Speed on every
/// CPU"): on AVX-512 and AVX2 a fused step takes 0.42-0.79x libtorch's time; the portable
/// path (x86-64's baseline has no FMA, so every multiply-add is a library call) takes
/// 2.1-3.2x, and there libtorch's ops are used instead.
pub fn fused_kernels_pay(path: Simd) -> bool {
    path >= Simd::Avx2
}

/// The CPU's model name with its family and model numbers (`/proc/cpuinfo`), for
/// benchmark figures and a run's `host` events: speeds are compared only as ratios within
/// one machine, and the docs name the CPU beside every figure. The numbers tell apart
/// CPUs a VM names alike ("AMD EPYC" is Zen 1, Zen 3 or Zen 5 here).
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| cpu_model_of(&t))
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// `cpu_model` of a `/proc/cpuinfo` text (its first processor's fields).
fn cpu_model_of(cpuinfo: &str) -> Option<String> {
    let field = |name: &str| {
        cpuinfo.lines().find_map(|l| {
            let (key, value) = l.split_once(':')?;
            (key.trim() == name).then(|| value.trim().to_string())
        })
    };
    let name = field("model name")?;
    Some(match (field("cpu family"), field("model")) {
        (Some(family), Some(model)) => format!("{name} (family {family} model {model})"),
        _ => name,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_narrower_path_can_be_asked_for_never_a_wider_one() {
        assert_eq!(choose(None, Simd::Avx512), (Simd::Avx512, None));
        assert_eq!(choose(Some("avx2"), Simd::Avx512), (Simd::Avx2, None));
        assert_eq!(choose(Some("portable"), Simd::Avx2), (Simd::Portable, None));
        let (s, note) = choose(Some("avx512"), Simd::Avx2);
        assert_eq!(s, Simd::Avx2);
        assert!(note.unwrap().contains("more than this CPU has"));
        let (s, note) = choose(Some("sse9"), Simd::Avx2);
        assert_eq!(s, Simd::Avx2);
        assert!(note.unwrap().contains("use portable, avx2 or avx512"));
        assert!(Simd::Portable.available());
        assert!(Simd::ALL.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn the_cpu_is_named_with_its_family_and_model() {
        let zen5 = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\nstepping\t: 1\n\nprocessor\t: 1\nmodel\t\t: 9\n";
        assert_eq!(
            cpu_model_of(zen5).as_deref(),
            Some("AMD EPYC (family 26 model 2)")
        );
        let bare = "model name : Some CPU\n";
        assert_eq!(cpu_model_of(bare).as_deref(), Some("Some CPU"));
        assert_eq!(cpu_model_of("flags : avx2\n"), None);
    }

    #[test]
    fn with_sets_the_path_on_this_thread_only_and_restores_it() {
        let outside = active();
        let inside = with(Simd::Portable, || {
            let other = std::thread::spawn(active).join().unwrap();
            (active(), other)
        });
        assert_eq!(inside, (Simd::Portable, process()));
        assert_eq!(active(), outside);
    }
}
