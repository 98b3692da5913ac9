<?xml version="1.0" encoding="UTF-8"?>
<!-- A four-arm intersection: a signalised centre node and four arm ends 100 m out (clients/sumo/README.md). -->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="C" x="0.0" y="0.0" type="traffic_light"/>
    <node id="N" x="0.0" y="100.0" type="priority"/>
    <node id="S" x="0.0" y="-100.0" type="priority"/>
    <node id="E" x="100.0" y="0.0" type="priority"/>
    <node id="W" x="-100.0" y="0.0" type="priority"/>
</nodes>
