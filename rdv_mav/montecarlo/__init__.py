"""Monte Carlo studies (``rdv-mav montecarlo``): seeded trials, resumable results, plots. See docs/montecarlo.md."""
