//! What machine the numbers come from (`machine.json`).
//!
//! # Overview
//!
//! [`Machine::collect`] reads, without changing anything: the CPU model and online CPUs
//! (`/proc/cpuinfo`, `/sys/devices/system/cpu/online`), the hypervisor flag, the kernel release
//! and version (`uname`), its preemption model ([`Preemption`]: `/sys/kernel/realtime`, then
//! `/sys/kernel/debug/sched/preempt` if readable, then `preempt=` on the command line, then the
//! build configuration in `/proc/config.gz`, then `uname -v`), `CONFIG_HZ`, the clocksource, the
//! cpufreq governor and cpuidle driver, the RT throttling budget
//! (`sched_rt_runtime_us`/`sched_rt_period_us`), memory, the RT settings the stages request,
//! and the tools found (`cyclictest`, `stress-ng`). The harness adds the cores used and, after
//! the run, what each measuring thread verifiably had in force.
//!
//! # Why
//!
//! A latency number is meaningless without its machine: the same loop shows 5 µs on an
//! isolated `PREEMPT_RT` core and milliseconds in a VM whose vCPU the hypervisor deschedules.
//! Every fact that changes the tail is recorded with the results, so they can be interpreted and
//! compared honestly.

use std::collections::BTreeMap;
use std::io::Read;

use serde::Serialize;

/// The kernel's preemption model and where it was read.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Preemption {
    /// `none`, `voluntary`, `full`, `lazy` or `rt` (`unknown` if nothing said).
    pub model: String,
    /// Whether the kernel is `PREEMPT_RT`.
    pub realtime: bool,
    /// Whether the model can be switched at boot (`PREEMPT_DYNAMIC`).
    pub dynamic: bool,
    /// Where `model` came from.
    pub source: String,
}

/// The machine description. See the [module docs](self).
#[derive(Debug, Clone, Serialize, Default)]
pub struct Machine {
    /// Host name.
    pub hostname: String,
    /// `model name` of the first CPU.
    pub cpu_model: String,
    /// Online CPUs.
    pub cpus_online: Vec<usize>,
    /// Whether `/proc/cpuinfo` has the `hypervisor` flag (a virtual machine).
    pub virtual_machine: bool,
    /// `uname -r`.
    pub kernel_release: String,
    /// `uname -v`.
    pub kernel_version: String,
    /// Preemption model.
    pub preemption: Option<Preemption>,
    /// `CONFIG_HZ`, if the configuration is readable.
    pub hz: Option<u64>,
    /// Current clocksource.
    pub clocksource: String,
    /// cpufreq governor of CPU 0 (or why there is none).
    pub governor: String,
    /// cpuidle driver (or why there is none).
    pub cpuidle_driver: String,
    /// `/proc/sys/kernel/sched_rt_runtime_us` (RT throttling budget per period).
    pub sched_rt_runtime_us: Option<i64>,
    /// `/proc/sys/kernel/sched_rt_period_us`.
    pub sched_rt_period_us: Option<i64>,
    /// `MemTotal` in KiB.
    pub memory_total_kib: Option<u64>,
    /// Kernel command line.
    pub cmdline: String,
    /// Whether the harness runs as root.
    pub root: bool,
    /// Tools found: name → version (or `installed`).
    pub tools: BTreeMap<String, String>,
    /// Cores used: role → CPU.
    pub cores: BTreeMap<String, usize>,
    /// RT settings requested for the measuring threads (the product's defaults).
    pub rt_settings: serde_json::Value,
    /// The load during the run.
    pub load: String,
    /// What each stage's measuring thread had in force (filled after the run).
    pub rt_in_force: BTreeMap<String, serde_json::Value>,
}

fn read(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

/// `uname(2)` fields: (nodename, release, version).
fn uname() -> (String, String, String) {
    // SAFETY: utsname is plain data; uname fills it with NUL-terminated strings.
    unsafe {
        let mut u: libc::utsname = std::mem::zeroed();
        if libc::uname(&mut u) != 0 {
            return Default::default();
        }
        let s = |f: &[libc::c_char]| {
            std::ffi::CStr::from_ptr(f.as_ptr())
                .to_string_lossy()
                .into_owned()
        };
        (s(&u.nodename), s(&u.release), s(&u.version))
    }
}

/// The selected entry of `/sys/kernel/debug/sched/preempt`: `none voluntary (full) lazy` →
/// `full`.
pub fn parse_debugfs_preempt(text: &str) -> Option<String> {
    let start = text.find('(')?;
    let end = text[start..].find(')')? + start;
    Some(text[start + 1..end].trim().to_string())
}

/// From a kernel `.config`: (boot-default preemption model, `PREEMPT_RT`, `PREEMPT_DYNAMIC`,
/// `CONFIG_HZ`).
pub fn parse_kernel_config(config: &str) -> (Option<String>, bool, bool, Option<u64>) {
    let set = |key: &str| config.lines().any(|l| l.trim() == format!("{key}=y"));
    let rt = set("CONFIG_PREEMPT_RT");
    let model = if rt {
        Some("rt")
    } else if set("CONFIG_PREEMPT_NONE") {
        Some("none")
    } else if set("CONFIG_PREEMPT_VOLUNTARY") {
        Some("voluntary")
    } else if set("CONFIG_PREEMPT_LAZY") {
        Some("lazy")
    } else if set("CONFIG_PREEMPT") {
        Some("full")
    } else {
        None
    };
    let hz = config
        .lines()
        .find_map(|l| l.trim().strip_prefix("CONFIG_HZ="))
        .and_then(|v| v.parse().ok());
    (
        model.map(str::to_string),
        rt,
        set("CONFIG_PREEMPT_DYNAMIC"),
        hz,
    )
}

fn kernel_config() -> Option<String> {
    let f = std::fs::File::open("/proc/config.gz").ok()?;
    let mut s = String::new();
    flate2::read::GzDecoder::new(f)
        .read_to_string(&mut s)
        .ok()?;
    Some(s)
}

/// The preemption model, from the most to the least authoritative source.
pub fn preemption(
    sys_realtime: Option<&str>,
    debugfs: Option<&str>,
    cmdline: &str,
    config: Option<&str>,
    uname_v: &str,
) -> Preemption {
    let (cfg_model, cfg_rt, cfg_dyn, _) = config.map(parse_kernel_config).unwrap_or_default();
    let dynamic = cfg_dyn || uname_v.contains("PREEMPT_DYNAMIC");
    let realtime = sys_realtime == Some("1") || cfg_rt || uname_v.contains("PREEMPT_RT");
    let p = |model: String, source: &str| Preemption {
        model,
        realtime,
        dynamic,
        source: source.to_string(),
    };
    if realtime {
        return p(
            "rt".into(),
            "PREEMPT_RT (/sys/kernel/realtime, config or uname)",
        );
    }
    if let Some(m) = debugfs.and_then(parse_debugfs_preempt) {
        return p(m, "/sys/kernel/debug/sched/preempt");
    }
    if let Some(m) = cmdline
        .split_whitespace()
        .find_map(|w| w.strip_prefix("preempt="))
    {
        return p(m.to_string(), "preempt= on the kernel command line");
    }
    if let Some(m) = cfg_model {
        let src = if dynamic {
            "/proc/config.gz (boot default of PREEMPT_DYNAMIC; no preempt= on the command line)"
        } else {
            "/proc/config.gz"
        };
        return p(m, src);
    }
    let m = if uname_v.contains("PREEMPT") {
        "full"
    } else {
        "unknown"
    };
    p(m.into(), "uname -v")
}

impl Machine {
    /// Reads the machine. See the [module docs](self).
    pub fn collect() -> Machine {
        let cpuinfo = read("/proc/cpuinfo").unwrap_or_default();
        let cpu_model = cpuinfo
            .lines()
            .find_map(|l| l.strip_prefix("model name"))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
            .unwrap_or_else(|| "unknown".into());
        let virtual_machine = cpuinfo
            .lines()
            .filter(|l| l.starts_with("flags"))
            .any(|l| l.split_whitespace().any(|f| f == "hypervisor"));
        let (hostname, kernel_release, kernel_version) = uname();
        let cmdline = read("/proc/cmdline").unwrap_or_default();
        let config = kernel_config();
        let pre = preemption(
            read("/sys/kernel/realtime").as_deref(),
            read("/sys/kernel/debug/sched/preempt").as_deref(),
            &cmdline,
            config.as_deref(),
            &kernel_version,
        );
        let hz = config.as_deref().and_then(|c| parse_kernel_config(c).3);
        let governor = read("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor")
            .unwrap_or_else(|| "none (no cpufreq: frequency set by the host)".into());
        let cpuidle_driver =
            read("/sys/devices/system/cpu/cpuidle/current_driver").unwrap_or_else(|| "none".into());
        let memory_total_kib = read("/proc/meminfo").and_then(|m| {
            m.lines()
                .find_map(|l| l.strip_prefix("MemTotal:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        });
        let num = |p| read(p).and_then(|v| v.parse().ok());
        Machine {
            hostname,
            cpu_model,
            cpus_online: parse_cpu_list(
                &read("/sys/devices/system/cpu/online").unwrap_or_default(),
            ),
            virtual_machine,
            kernel_release,
            kernel_version,
            preemption: Some(pre),
            hz,
            clocksource: read("/sys/devices/system/clocksource/clocksource0/current_clocksource")
                .unwrap_or_else(|| "unknown".into()),
            governor,
            cpuidle_driver,
            sched_rt_runtime_us: num("/proc/sys/kernel/sched_rt_runtime_us"),
            sched_rt_period_us: num("/proc/sys/kernel/sched_rt_period_us"),
            memory_total_kib,
            cmdline,
            // SAFETY: geteuid has no preconditions.
            root: unsafe { libc::geteuid() } == 0,
            ..Machine::default()
        }
    }

    /// Indented text lines for the report.
    pub fn text(&self) -> String {
        let pre = self
            .preemption
            .as_ref()
            .map(|p| {
                format!(
                    "{}{}{} (from {})",
                    p.model,
                    if p.realtime {
                        ", PREEMPT_RT"
                    } else {
                        ", not PREEMPT_RT"
                    },
                    if p.dynamic { ", PREEMPT_DYNAMIC" } else { "" },
                    p.source
                )
            })
            .unwrap_or_else(|| "unknown".into());
        let mut s = String::new();
        let mut line = |k: &str, v: String| s.push_str(&format!("  {k:<18} {v}\n"));
        line(
            "cpu",
            format!(
                "{} x {}{}",
                self.cpus_online.len(),
                self.cpu_model,
                if self.virtual_machine {
                    " (virtual machine)"
                } else {
                    ""
                }
            ),
        );
        line(
            "kernel",
            format!("{} {}", self.kernel_release, self.kernel_version),
        );
        line("preemption", pre);
        line(
            "HZ",
            self.hz.map(|h| h.to_string()).unwrap_or_else(|| "?".into()),
        );
        line("clocksource", self.clocksource.clone());
        line("governor", self.governor.clone());
        line("cpuidle", self.cpuidle_driver.clone());
        line(
            "RT throttling",
            match (self.sched_rt_runtime_us, self.sched_rt_period_us) {
                (Some(r), Some(p)) => format!("{r} us per {p} us"),
                _ => "?".into(),
            },
        );
        let cores: Vec<String> = self
            .cores
            .iter()
            .map(|(k, v)| format!("{k} on CPU {v}"))
            .collect();
        line("cores", cores.join(", "));
        let tools: Vec<String> = self.tools.iter().map(|(k, v)| format!("{k} {v}")).collect();
        line(
            "tools",
            if tools.is_empty() {
                "none".into()
            } else {
                tools.join(", ")
            },
        );
        line("load", self.load.clone());
        line("root", self.root.to_string());
        s
    }
}

/// Jiffies of one CPU from `/proc/stat`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CpuTimes {
    /// CPU index.
    pub cpu: usize,
    /// Running something (user, nice, system, irq, softirq).
    pub busy: u64,
    /// Stolen by the hypervisor: the vCPU wanted to run and did not.
    pub steal: u64,
    /// All of the above plus idle and iowait.
    pub total: u64,
}

/// The `cpuN` lines of `/proc/stat`.
pub fn parse_proc_stat(text: &str) -> Vec<CpuTimes> {
    text.lines()
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            let cpu = f.next()?.strip_prefix("cpu")?.parse::<usize>().ok()?;
            let v: Vec<u64> = f.take(8).filter_map(|x| x.parse().ok()).collect();
            if v.len() < 8 {
                return None;
            }
            let (idle, iowait, steal) = (v[3], v[4], v[7]);
            let total: u64 = v.iter().sum();
            Some(CpuTimes {
                cpu,
                busy: total - idle - iowait - steal,
                steal,
                total,
            })
        })
        .collect()
}

/// Now, for every CPU.
pub fn cpu_times() -> Vec<CpuTimes> {
    parse_proc_stat(&read("/proc/stat").unwrap_or_default())
}

/// How busy a CPU was between two [`cpu_times`] snapshots.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct CpuUse {
    /// CPU index.
    pub cpu: usize,
    /// Percent of the time it ran something (our stage included).
    pub busy_pct: f64,
    /// Percent of the time the hypervisor took it away (VM stalls).
    pub steal_pct: f64,
}

/// Use of `cpus` between `before` and `after`.
pub fn cpu_use(before: &[CpuTimes], after: &[CpuTimes], cpus: &[usize]) -> Vec<CpuUse> {
    cpus.iter()
        .filter_map(|&c| {
            let a = before.iter().find(|t| t.cpu == c)?;
            let b = after.iter().find(|t| t.cpu == c)?;
            let total = b.total.saturating_sub(a.total).max(1) as f64;
            Some(CpuUse {
                cpu: c,
                busy_pct: 100.0 * b.busy.saturating_sub(a.busy) as f64 / total,
                steal_pct: 100.0 * b.steal.saturating_sub(a.steal) as f64 / total,
            })
        })
        .collect()
}

/// `0-1,4` → `[0, 1, 4]`.
pub fn parse_cpu_list(s: &str) -> Vec<usize> {
    let mut out = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                if let (Ok(a), Ok(b)) = (a.trim().parse::<usize>(), b.trim().parse::<usize>()) {
                    out.extend(a..=b);
                }
            }
            None => out.extend(part.trim().parse::<usize>().ok()),
        }
    }
    out
}

/// A short description of what a measuring thread had in force, from an `RtReport` JSON.
pub fn in_force_text(rt: &serde_json::Value) -> String {
    let f = &rt["in_force"];
    if f.is_null() {
        return "unknown".into();
    }
    let failed: Vec<String> = rt["steps"]
        .as_array()
        .map(|steps| {
            steps
                .iter()
                .filter(|s| s["outcome"]["status"] == "failed")
                .map(|s| s["name"].as_str().unwrap_or("?").to_string())
                .collect()
        })
        .unwrap_or_default();
    let locked = match f["locked_memory_kib"].as_u64() {
        Some(k) if k > 0 => "memory locked",
        Some(_) => "memory NOT locked",
        None => "memory lock unknown",
    };
    let mut s = format!(
        "{} prio {}, CPUs {}, {locked}, cpu_dma_latency {}",
        f["policy"].as_str().unwrap_or("?"),
        f["priority"],
        f["affinity"],
        match f["cpu_dma_latency_us"].as_i64() {
            Some(v) => format!("{v} us"),
            None => "?".into(),
        }
    );
    if !failed.is_empty() {
        s.push_str(&format!(" (FAILED: {})", failed.join(", ")));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preemption_sources_in_order() {
        let cfg = "CONFIG_PREEMPT_NONE=y\nCONFIG_PREEMPT_DYNAMIC=y\nCONFIG_HZ=250\n";
        let p = preemption(None, None, "quiet", Some(cfg), "#1 SMP PREEMPT_DYNAMIC");
        assert_eq!(p.model, "none");
        assert!(p.dynamic && !p.realtime);
        assert!(p.source.contains("config.gz"));
        let p = preemption(None, None, "preempt=full", Some(cfg), "");
        assert_eq!(
            (p.model.as_str(), p.source.contains("command line")),
            ("full", true)
        );
        let p = preemption(None, Some("none voluntary (full) lazy"), "", Some(cfg), "");
        assert_eq!(p.model, "full");
        let p = preemption(Some("1"), None, "", None, "");
        assert!(p.realtime);
        assert_eq!(p.model, "rt");
        assert_eq!(preemption(None, None, "", None, "#1 SMP").model, "unknown");
        assert_eq!(parse_kernel_config(cfg).3, Some(250));
    }

    #[test]
    fn cpu_use_from_proc_stat() {
        let a = parse_proc_stat(
            "cpu  9 0 9 9 0 0 0 0 0 0\ncpu0 100 0 50 800 50 0 0 0 0 0\ncpu1 10 0 0 90 0 0 0 0 0 0\n",
        );
        assert_eq!(a.len(), 2);
        assert_eq!(
            a[0],
            CpuTimes {
                cpu: 0,
                busy: 150,
                steal: 0,
                total: 1000
            }
        );
        let b = parse_proc_stat("cpu0 130 0 70 850 50 0 0 0 0 0\ncpu1 10 0 0 180 0 0 0 10 0 0\n");
        let u = cpu_use(&a, &b, &[0, 1, 2]);
        assert_eq!(u.len(), 2);
        assert_eq!((u[0].busy_pct, u[0].steal_pct), (50.0, 0.0));
        assert_eq!((u[1].busy_pct, u[1].steal_pct), (0.0, 10.0));
    }

    #[test]
    fn cpu_lists() {
        assert_eq!(parse_cpu_list("0-1"), vec![0, 1]);
        assert_eq!(parse_cpu_list("0,2-3\n"), vec![0, 2, 3]);
        assert!(parse_cpu_list("").is_empty());
    }

    #[test]
    fn collect_fills_the_basics() {
        let m = Machine::collect();
        assert!(!m.kernel_release.is_empty());
        assert!(m.preemption.is_some());
        assert!(m.text().contains("preemption"));
    }
}
