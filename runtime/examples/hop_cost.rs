//! The cost of one hop's transport for a sample block, copied or in place.
//!
//! `cargo run --release -p hybrot-runtime --example hop_cost [-- MESSAGES]`
//!
//! One process publishes and receives on one service (the same settings a
//! stage uses for `/acq/samples`), so the figure is the transport's own work
//! per message with no scheduling in it: building the block, the loan, the
//! write, delivery and notification, and reading it back. Two ways:
//! - copy: the block is built in a local value, copied into the loaned slot
//!   (`send`) and copied out again by the reader (`receive`), as every hop did
//!   before issue 9;
//! - in place: the block is written straight into the loaned slot
//!   (`publish_in_place`) and read where it lies (`receive_with`).

use hybrot_ipc_schema::{SampleBlock, TraceHeader, MAX_BLOCK_SAMPLES};
use hybrot_runtime::{monotonic_ns, Ipc, Rate};

fn fill(block: &mut SampleBlock, i: u64) {
    block.first_sample = i * MAX_BLOCK_SAMPLES as u64;
    block.len = MAX_BLOCK_SAMPLES as u32;
    block.channel_count = 2;
    for k in 0..MAX_BLOCK_SAMPLES {
        block.t_acq_ns[k] = i + k as u64;
        block.column_mut(0)[k] = k as f32;
        block.column_mut(1)[k] = -(k as f32);
    }
    block.trace = TraceHeader::new(block.first_sample, i);
}

fn main() -> anyhow::Result<()> {
    let n: u64 = std::env::args().nth(1).map_or(Ok(200_000), |a| a.parse())?;
    let prefix = format!("hopcost{}_", std::process::id());
    let ipc = Ipc::open("hop-cost", &prefix)?;
    let mut out = ipc.output::<SampleBlock>("bench/blocks", Rate::Samples)?;
    let input = ipc.input::<SampleBlock>("bench/blocks", Rate::Samples)?;
    let mut checksum = 0.0f64;
    for round in 0..3 {
        let t0 = monotonic_ns();
        for i in 0..n {
            let mut block = SampleBlock::default();
            fill(&mut block, i);
            out.send(&block)?;
            if let Some(b) = input.receive()? {
                checksum += f64::from(b.value(1, MAX_BLOCK_SAMPLES - 1));
            }
        }
        let copy_ns = (monotonic_ns() - t0) as f64 / n as f64;
        let t0 = monotonic_ns();
        for i in 0..n {
            out.publish_in_place(|b| {
                fill(b, i);
                true
            })?;
            if let Some(v) = input.receive_with(|b| b.value(1, MAX_BLOCK_SAMPLES - 1))? {
                checksum += f64::from(v);
            }
        }
        let in_place_ns = (monotonic_ns() - t0) as f64 / n as f64;
        println!(
            "round {round}: {n} blocks of {MAX_BLOCK_SAMPLES}x2 samples ({} bytes): copy {copy_ns:.0} ns/hop, in place {in_place_ns:.0} ns/hop",
            std::mem::size_of::<SampleBlock>()
        );
    }
    drop((out, input, ipc));
    hybrot_runtime::ipc::remove_prefix_resources(&prefix);
    eprintln!("(checksum {checksum})");
    Ok(())
}
