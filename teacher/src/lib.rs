//! Scripted B-Pref teachers and the human labelling client.
