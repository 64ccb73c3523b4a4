"""Progressive Mitsuba rendering for the convergence monitor."""
