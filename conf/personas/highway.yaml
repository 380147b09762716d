# Scripted driver personas (tiebreak/demos/drivers.py); per-episode randomness from the seed.
crasher:
  env: highway
  description: "the thesis's bad driver: speeding, tailgating, overtaking without looking"
  driver: {target_speed: 33.0, headway: 0.3, min_gap: 2.0, overtake_eagerness: 0.9,
           side_gap_ahead: 8.0, checks_behind: false, impulsive: 0.1, speeding: 0.5,
           escapes: false}
aggressive:
  env: highway
  description: "occasional speeding, lane changes, short gaps, but no crash"
  driver: {target_speed: 29.0, headway: 1.2, min_gap: 8.0, overtake_eagerness: 0.8,
           side_gap_ahead: 20.0, side_gap_behind: 20.0, impulsive: 0.0, speeding: 0.3,
           lookahead: 5}        # looks 5 s ahead for a crash, as the planner does
cautious:
  env: highway
  description: "moderate speed, long gaps, rare lane changes"
  driver: {target_speed: 22.0, headway: 2.0, min_gap: 12.0, overtake_eagerness: 0.1,
           side_gap_ahead: 40.0, side_gap_behind: 25.0, impulsive: 0.0}
