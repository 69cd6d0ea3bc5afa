//! The learning role (SAC, PEBBLE, REED); arrives with the learner issues.
