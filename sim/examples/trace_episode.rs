//! One episode step by step (a development aid): `trace_episode FILE.mcap [EVERY]`. Per printed
//! step: each gripper's TCP (mm) and holding flag, the active object's offset from the left TCP
//! (observation 117..120, mm) and its destination's offset from it (123..126, mm), the done
//! flags, the left and right position targets (mm) and grip commands of the action, and each
//! gripper's release progress (the observation's last two floats).
use foresight_common::mcap_episode::read_episode;

fn mm(v: &[f32]) -> String {
    let p: Vec<String> = v.iter().map(|x| format!("{:.0}", x * 1000.0)).collect();
    format!("({})", p.join(", "))
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let file = args
        .next()
        .ok_or_else(|| anyhow::anyhow!("usage: trace_episode FILE.mcap [EVERY]"))?;
    let every: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(2);
    let ep = read_episode(&file)?;
    println!(
        "{} ({}): {} steps, success {}, events {:?}",
        ep.id,
        ep.task,
        ep.len(),
        ep.is_success(),
        ep.stage_events
            .iter()
            .map(|e| (e.stage, e.step, format!("{:?}", e.kind)))
            .collect::<Vec<_>>()
    );
    for (t, s) in ep.steps.iter().enumerate().step_by(every.max(1)) {
        let o = &s.obs;
        println!(
            "t{t} L {} held {:.0} | R {} held {:.0} | L-active {} | dest-active {} | done {:?} | act L {} grip {:.2} R {} grip {:.2} | release progress {:.2} {:.2}",
            mm(&o[0..3]),
            o[5],
            mm(&o[6..9]),
            o[11],
            mm(&o[117..120]),
            mm(&o[123..126]),
            &o[126..130],
            mm(&s.action[0..3]),
            s.action[4],
            mm(&s.action[5..8]),
            s.action[9],
            o[o.len() - 2],
            o[o.len() - 1]
        );
    }
    Ok(())
}
