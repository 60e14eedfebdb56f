<?xml version="1.0" encoding="UTF-8"?>
<!-- The road's two ends. SUMO's network frame is ego_sim's world frame: x east, y north [m]. -->
<nodes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/nodes_file.xsd">
    <node id="start" x="0.0" y="0.0" type="priority"/>
    <node id="end" x="3000.0" y="0.0" type="priority"/>
</nodes>
