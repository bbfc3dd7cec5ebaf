"""``rdv-mav swarm``: the SITL and one bridge process per vehicle, scored on ground truth."""
