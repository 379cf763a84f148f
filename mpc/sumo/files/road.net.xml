<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-13T03:29:46.862461+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="road.nod.xml"/>
        <edge-files value="road.edg.xml"/>
    </input>

    <output>
        <output-file value="road.net.xml"/>
    </output>

    <junctions>
        <no-turnarounds value="true"/>
    </junctions>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,25000.00,50.00" origBoundary="0.00,0.00,25000.00,50.00" projParameter="!"/>

    <edge id="ego" from="ego_start" to="ego_end" priority="-1">
        <lane id="ego_0" index="0" speed="36.11" length="25000.00" shape="0.00,-1.60 25000.00,-1.60"/>
    </edge>
    <edge id="reference" from="reference_start" to="reference_end" priority="-1">
        <lane id="reference_0" index="0" speed="36.11" length="25000.00" shape="0.00,48.40 25000.00,48.40"/>
    </edge>

    <junction id="ego_end" type="dead_end" x="25000.00" y="0.00" incLanes="ego_0" intLanes="" shape="25000.00,-3.20 25000.00,0.00"/>
    <junction id="ego_start" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-3.20"/>
    <junction id="reference_end" type="dead_end" x="25000.00" y="50.00" incLanes="reference_0" intLanes="" shape="25000.00,46.80 25000.00,50.00"/>
    <junction id="reference_start" type="dead_end" x="0.00" y="50.00" incLanes="" intLanes="" shape="0.00,50.00 0.00,46.80"/>

</net>
