<?xml version="1.0" encoding="UTF-8"?>
<!-- speedmpc's bundled SUMO road: two parallel straight roads, 25 km each (see mpc/sumo/native.py). -->
<nodes>
    <node id="ego_start" x="0.0" y="0.0"/>
    <node id="ego_end" x="25000.0" y="0.0"/>
    <node id="reference_start" x="0.0" y="50.0"/>
    <node id="reference_end" x="25000.0" y="50.0"/>
</nodes>
