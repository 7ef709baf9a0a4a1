//! Helpers for the end-to-end tests: find the built binaries, start a real `hrmap-server`
//! process on loopback port 0, wait until it is ready, and stop it.
