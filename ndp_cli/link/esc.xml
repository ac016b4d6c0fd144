<?xml version="1.0"?>
<!-- ESC_INFO (290) and ESC_STATUS (291) as MAVLink's common.xml defines them (ids, field names, types and
     order as upstream; descriptions ndp's own). pymavlink 2.4.50's common dialect lacks both; ndp_cli.link.dialect
     generates one dialect from pymavlink's common.xml and this file with pymavlink's generator (mavgen). -->
<mavlink>
  <messages>
    <message id="290" name="ESC_INFO">
      <description>Slow-rate ESC information for up to four ESCs from index on: packet counter, connection, status bits, failures, errors and temperatures.</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message (0, 4, 8, ...).</field>
      <field type="uint64_t" name="time_usec" units="us">Time of the data (since boot or UNIX epoch; the receiver tells them apart by magnitude).</field>
      <field type="uint16_t" name="counter">Number of ESC data packets received.</field>
      <field type="uint8_t" name="count">Number of ESCs over all messages of this type; entries beyond it carry no data.</field>
      <field type="uint8_t" name="connection_type">ESC protocol (MAVLink ESC_CONNECTION_TYPE).</field>
      <field type="uint8_t" name="info" display="bitmask">One bit per ESC: set while the ESC is online.</field>
      <field type="uint16_t[4]" name="failure_flags" display="bitmask">Failure bits per ESC (MAVLink ESC_FAILURE_FLAGS).</field>
      <field type="uint32_t[4]" name="error_count">Errors each ESC reported since boot.</field>
      <field type="int16_t[4]" name="temperature" units="cdegC">Temperature of each ESC; INT16_MAX when not reported.</field>
    </message>
    <message id="291" name="ESC_STATUS">
      <description>Fast-rate ESC telemetry for up to four ESCs from index on: rotor speed, voltage and current.</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message (0, 4, 8, ...).</field>
      <field type="uint64_t" name="time_usec" units="us">Time of the data (since boot or UNIX epoch; the receiver tells them apart by magnitude).</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Rotor speed reported by each ESC, negative when spinning in reverse.</field>
      <field type="float[4]" name="voltage" units="V">Voltage each ESC measured.</field>
      <field type="float[4]" name="current" units="A">Current each ESC measured.</field>
    </message>
  </messages>
</mavlink>
