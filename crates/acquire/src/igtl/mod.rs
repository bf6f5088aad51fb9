//! OpenIGTLink input (the protocol PlusServer and 3D Slicer speak, port 18944 by
//! convention): the wire format ([`wire`]) and the client that is a frame source
//! ([`client`]). docs/protocol.md states the supported subset and the conventions.

pub mod client;
pub mod wire;

pub use client::{IgtlConfig, IgtlCounters, IgtlSource, IgtlStats, TestServer, DEFAULT_MAX_MESSAGE_BYTES, FRAME_QUEUE};
pub use wire::{Body, Header, Image, WireError};

#[cfg(test)]
mod tests;
