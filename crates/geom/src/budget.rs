//! The memory budget every size from outside (a flag, a header, a config) is checked
//! against before anything that large is allocated: `ECHO3D_MEMORY_BUDGET_MB` when set,
//! else 75% of the smaller of the memory the system says is available (Linux
//! `MemAvailable`) and the process's address-space limit (`ulimit -v`), else 4 GiB.

/// The budget, bytes; an `ECHO3D_MEMORY_BUDGET_MB` that is set but no whole number of
/// megabytes of at least 1 is an error (it was ignored).
pub fn memory_budget_bytes() -> Result<u64, String> {
    if let Ok(v) = std::env::var("ECHO3D_MEMORY_BUDGET_MB") {
        return match v.trim().parse::<u64>() {
            Ok(mb) if mb >= 1 => Ok(mb.saturating_mul(1 << 20)),
            _ => Err(format!("ECHO3D_MEMORY_BUDGET_MB=`{v}` is not a whole number of megabytes (1 or more)")),
        };
    }
    let limit = match (available_bytes(), address_space_limit_bytes()) {
        (Some(a), Some(l)) => Some(a.min(l)),
        (a, l) => a.or(l),
    };
    Ok(limit.map_or(4 << 30, |a| a / 4 * 3))
}

/// The soft address-space limit (`ulimit -v`), when there is one.
fn address_space_limit_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = text.lines().find(|l| l.starts_with("Max address space"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

fn available_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb.saturating_mul(1024))
}

/// A request over the budget, or a budget that cannot be read.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum OverBudget {
    /// The request does not fit.
    #[error("{what} needs {} MB, over the memory budget of {} MB (set ECHO3D_MEMORY_BUDGET_MB to change it)", .bytes >> 20, .limit >> 20)]
    Over {
        /// What asked (the flag or field that set the size).
        what: String,
        /// Bytes it would take.
        bytes: u64,
        /// The budget.
        limit: u64,
    },
    /// `ECHO3D_MEMORY_BUDGET_MB` is set to something that is no budget.
    #[error("{0}")]
    Unreadable(String),
}

/// `Ok` when `bytes` fit the budget, else an error naming `what`.
pub fn check_budget(what: impl Into<String>, bytes: u64) -> Result<(), OverBudget> {
    let limit = memory_budget_bytes().map_err(OverBudget::Unreadable)?;
    if bytes <= limit {
        Ok(())
    } else {
        Err(OverBudget::Over { what: what.into(), bytes, limit })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_budget_is_positive_and_refuses_the_absurd() {
        assert!(memory_budget_bytes().expect("budget") > 1 << 20);
        let e = check_budget("--width/--height", u64::MAX).unwrap_err();
        assert!(e.to_string().contains("--width/--height") && e.to_string().contains("budget"), "{e}");
        assert!(check_budget("a little", 1024).is_ok());
    }
}
