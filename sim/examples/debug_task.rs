//! Development aid: trace one expert episode.
use foresight_common::Environment;
use foresight_sim::{Sim, expert_episode};

fn main() {
    let task = std::env::args().nth(1).unwrap_or("set_paper_roll".into());
    let seed: u64 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let ep = expert_episode(&task, seed);
    println!("len {} points {:?}", ep.len(), ep.stage_points());
    for e in &ep.stage_events {
        println!("  {:?}", e);
    }
    // replay actions and print world state every 10 steps
    let mut sim = Sim::new();
    sim.reset(&task, seed).unwrap();
    for (i, s) in ep.steps.iter().enumerate() {
        sim.step(&s.action).unwrap();
        let w = sim.world().unwrap();
        if i % 10 == 0 || i + 1 == ep.steps.len() {
            let objs: Vec<String> = (0..w.objs.len())
                .map(|o| {
                    let p = w.pos(o);
                    format!("{}({:.3},{:.3},{:.3})", w.objs[o].name, p.x, p.y, p.z)
                })
                .collect();
            println!(
                "{i}: L({:.3},{:.3},{:.3} g{:.1} h{:?}) R({:.3},{:.3},{:.3} g{:.1} h{:?}) {}",
                w.grippers[0].pos.x,
                w.grippers[0].pos.y,
                w.grippers[0].pos.z,
                w.grippers[0].grip,
                w.grippers[0].held,
                w.grippers[1].pos.x,
                w.grippers[1].pos.y,
                w.grippers[1].pos.z,
                w.grippers[1].grip,
                w.grippers[1].held,
                objs.join(" ")
            );
        }
    }
}
