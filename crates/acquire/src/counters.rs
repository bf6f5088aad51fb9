//! Counters that one thread bumps and others read without a lock, and their plain
//! snapshots (what the JSON summaries and the GUI show): one macro writes both, so a field
//! is named once.

/// `name => snapshot { flags { f: "doc" } counts { c: "doc" } }`: the atomic struct, its
/// `Copy + Serialize` snapshot and `snapshot()`.
macro_rules! counters {
    ($(#[$m:meta])* $name:ident => $snap:ident {
        flags { $($(#[$fm:meta])* $flag:ident),* $(,)? }
        counts { $($(#[$cm:meta])* $count:ident),* $(,)? }
    }) => {
        $(#[$m])*
        #[derive(Debug, Default)]
        pub struct $name {
            $($(#[$fm])* pub $flag: std::sync::atomic::AtomicBool,)*
            $($(#[$cm])* pub $count: std::sync::atomic::AtomicU64,)*
        }

        #[doc = concat!("[`", stringify!($name), "`] at one moment.")]
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
        pub struct $snap {
            $($(#[$fm])* pub $flag: bool,)*
            $($(#[$cm])* pub $count: u64,)*
        }

        impl $name {
            /// The counters now (each read on its own, relaxed).
            pub fn snapshot(&self) -> $snap {
                use std::sync::atomic::Ordering::Relaxed;
                $snap { $($flag: self.$flag.load(Relaxed),)* $($count: self.$count.load(Relaxed),)* }
            }
        }
    };
}

pub(crate) use counters;
