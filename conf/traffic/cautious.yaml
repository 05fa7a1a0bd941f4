# Traffic rules that pass less (traffic=cautious): a pass's line is not checked against the other cars
# along the way, a car close ahead and just off the path is not followed early, and a car alongside draws
# the line to 3 m beside it. The teacher finishes fewer races from last with them (7 of 10 against 10) but
# touches less, and its DAgger students learnt to race cleanly (docs/results.md, "Racing in traffic").
near_margin: 0.0
alongside: 3.0
alongside_pull: true
pass_others: 0.0
