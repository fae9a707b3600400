//! Linux `/proc` readers for watching processes from outside: the soak benchmark (memory
//! and descriptors of the controller and its twin) and the kill tests (the twin a run
//! started). Each reader returns `None` (or nothing) for a process that is gone or not
//! readable: a process can end between any two reads.

/// The fields of `/proc/PID/stat` the watchers use.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcStat {
    pub pid: u32,
    /// The command name, as the kernel keeps it: at most 15 bytes.
    pub comm: String,
    /// `R`, `S`, `D`, `Z` (zombie), ...
    pub state: char,
    pub ppid: u32,
}

/// Longest command name the kernel keeps (`TASK_COMM_LEN - 1`).
const COMM_MAX: usize = 15;

impl ProcStat {
    /// Parses a `stat` line: `pid (comm) state ppid ...`, where comm may hold spaces and
    /// parentheses, so the fields after it are split after the last `)`.
    pub fn parse(line: &str) -> Option<Self> {
        let (open, close) = (line.find('(')?, line.rfind(')')?);
        let pid = line[..open].trim().parse().ok()?;
        let mut rest = line.get(close + 1..)?.split_whitespace();
        let state = rest.next()?.chars().next()?;
        let ppid = rest.next()?.parse().ok()?;
        Some(Self { pid, comm: line[open + 1..close].to_string(), state, ppid })
    }

    /// Whether this is the process of program `name` (compared as the kernel truncates it).
    pub fn is_named(&self, name: &str) -> bool {
        let kept = &name.as_bytes()[..name.len().min(COMM_MAX)];
        self.comm.as_bytes() == kept
    }

    /// Whether it has ended (a zombie nobody has reaped yet counts as ended).
    pub fn is_zombie(&self) -> bool {
        self.state == 'Z'
    }
}

/// `/proc/PID/stat`, parsed.
pub fn stat(pid: u32) -> Option<ProcStat> {
    ProcStat::parse(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

/// Every process whose parent is `parent`.
pub fn children(parent: u32) -> Vec<ProcStat> {
    let Ok(dir) = std::fs::read_dir("/proc") else { return Vec::new() };
    dir.flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter_map(stat)
        .filter(|s| s.ppid == parent)
        .collect()
}

/// Resident memory (`VmRSS`), KiB.
pub fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Open file descriptors.
pub fn open_fds(pid: u32) -> Option<u64> {
    std::fs::read_dir(format!("/proc/{pid}/fd")).ok().map(|d| d.count() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_lines_with_spaces_and_parentheses_in_the_name_parse() {
        let s = ProcStat::parse("4242 (hpsg (a) b) S 17 4242 4242 0 -1").unwrap();
        assert_eq!((s.pid, s.comm.as_str(), s.state, s.ppid), (4242, "hpsg (a) b", 'S', 17));
        assert!(ProcStat::parse("4242 hpsg S 17").is_none());
        assert!(ProcStat::parse("x (a) S 17").is_none());
        let long = ProcStat::parse("1 (hpsg-soak-contr) Z 0").unwrap();
        assert!(long.is_named("hpsg-soak-controller") && long.is_zombie());
        assert!(!long.is_named("hpsg-soak-other"));
        assert!(!ProcStat::parse("1 (hpsg) S 0").unwrap().is_named("hpsg-twin"));
    }

    #[test]
    fn this_process_is_a_child_of_its_parent() {
        let me = stat(std::process::id()).unwrap();
        assert!(children(me.ppid).iter().any(|c| c.pid == me.pid));
        assert!(rss_kib(me.pid).is_some_and(|k| k > 0));
        assert!(open_fds(me.pid).is_some_and(|n| n >= 1));
        assert!(stat(u32::MAX).is_none());
    }
}
