"""The chaos soak (`rdv-mav soak`, docs/soak.md): missions flown back to back in realtime, each with
a random, seeded `[[faults]]` schedule, and the invariants checked on what every mission left.

- :mod:`rdv_mav.soak.schedule`: the fault schedule of one mission (pure: a seed in, table rows out);
- :mod:`rdv_mav.soak.invariants`: the checks on one mission's output folder (ground truth, SITL and
  bridge summaries, logs, and the bridges' tlogs re-executed);
- :mod:`rdv_mav.soak.resources`: RSS and open file descriptors of the soak's child processes and of
  itself, sampled from /proc;
- :mod:`rdv_mav.soak.runner`: the mission loop and the report;
- :mod:`rdv_mav.soak.cli`: the command.
"""
