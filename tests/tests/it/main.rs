//! Every integration test in one binary (`cargo test -p hybrot-integration-tests
//! --test it`; one module per former file, so `pipeline::` picks one of them).
//! One binary links the stages' shared code once instead of nineteen times: the
//! release test build is shorter by that (docs/performance.md, "Build"). Each test
//! still runs the real stage binaries as separate processes under its own
//! iceoryx2 prefix.

mod codes;
mod comedi;
mod evaluate;
mod evolve;
mod experiment;
mod full_disk;
mod independent;
mod inject;
mod live_training;
mod pipeline;
mod replay;
mod report;
mod restarts;
mod robot;
mod robot_rescue;
mod robot_stage;
mod simulate;
mod sorting;
mod spikes;
mod systemd;
mod unprivileged;
