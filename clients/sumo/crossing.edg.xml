<?xml version="1.0" encoding="UTF-8"?>
<!-- Eight one-way edges of one lane (in and out on each arm); netconvert guesses the sidewalks and crossings. -->
<edges xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/edges_file.xsd">
    <edge id="NC" from="N" to="C" numLanes="1" speed="13.89"/>
    <edge id="CN" from="C" to="N" numLanes="1" speed="13.89"/>
    <edge id="SC" from="S" to="C" numLanes="1" speed="13.89"/>
    <edge id="CS" from="C" to="S" numLanes="1" speed="13.89"/>
    <edge id="EC" from="E" to="C" numLanes="1" speed="13.89"/>
    <edge id="CE" from="C" to="E" numLanes="1" speed="13.89"/>
    <edge id="WC" from="W" to="C" numLanes="1" speed="13.89"/>
    <edge id="CW" from="C" to="W" numLanes="1" speed="13.89"/>
</edges>
