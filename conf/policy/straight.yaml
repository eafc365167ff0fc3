# policy group: scripted baseline, full command on every track (a = +1): drives straight ahead.
name: straight
value: 1.0  # action held on all four tracks, in [-1, 1]
