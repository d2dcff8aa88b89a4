<?xml version='1.0' encoding='UTF-8'?>
<!-- PlotJuggler 3 layout of ebac_ros (README: "Viewing runs in Foxglove and PlotJuggler"). Load the data first (MCAP bag or ROS2 Topic Subscriber), then this layout. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="Step response and gains" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockSplitter orientation="|" count="2" sizes="0.500000;0.500000">
      <DockArea name="Step response: y, r, e">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/ebac_controller/state/y/position" color="#1f77b4"/>
        <curve name="/ebac_controller/state/r/position" color="#d62728"/>
        <curve name="/ebac_controller/state/e/position" color="#1ac938"/>
       </plot>
      </DockArea>
      <DockArea name="Drive: command v, feedback u, torque tau">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/effort_controller/commands/data[0]" color="#1f77b4"/>
        <curve name="/ebac_controller/state/u/position" color="#d62728"/>
        <curve name="/joint_states/motor_joint/effort" color="#1ac938"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.500000;0.500000">
      <DockArea name="Position gain K_p(e)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/ebac_controller/state/k_p/position" color="#1f77b4"/>
       </plot>
      </DockArea>
      <DockArea name="Velocity gain K_v(e)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/ebac_controller/state/k_v/position" color="#1f77b4"/>
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Poles" containers="1">
   <Container>
    <DockSplitter orientation="|" count="2" sizes="0.500000;0.500000">
     <DockArea name="s-plane: pole trails (x Re, y Im, rad/s); marker = pole at the cursor">
      <plot mode="XYPlot" style="LinesAndDots" flip_x="false" flip_y="false">
       <range left="-110" right="5" bottom="-50" top="50"/>
       <limitY/>
       <curve name="p0 (Re, Im)" curve_x="/dpm_monitor/poles/p0/position" curve_y="/dpm_monitor/poles/p0/velocity" color="#1f77b4"/>
       <curve name="p1 (Re, Im)" curve_x="/dpm_monitor/poles/p1/position" curve_y="/dpm_monitor/poles/p1/velocity" color="#d62728"/>
       <curve name="p2 (Re, Im)" curve_x="/dpm_monitor/poles/p2/position" curve_y="/dpm_monitor/poles/p2/velocity" color="#1ac938"/>
       <curve name="p3 (Re, Im)" curve_x="/dpm_monitor/poles/p3/position" curve_y="/dpm_monitor/poles/p3/velocity" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
      <DockArea name="Dominant damping ratio zeta">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/dpm_monitor/dominant/zeta/position" color="#1f77b4"/>
       </plot>
      </DockArea>
      <DockArea name="omega_n, bandwidth, margin (rad/s)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/dpm_monitor/dominant/wn_rad_s/position" color="#1f77b4"/>
        <curve name="/dpm_monitor/dominant/bandwidth_rad_s/position" color="#d62728"/>
        <curve name="/dpm_monitor/dominant/bandwidth_3db_rad_s/position" color="#1ac938"/>
        <curve name="/dpm_monitor/dominant/margin_rad_s/position" color="#ff7f0e"/>
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Diagnostics" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockArea name="Diagnostic levels (0 OK, 1 WARN, 2 ERROR)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY/>
       <curve name="/diagnostics/ebac_ros/joint_sim/joint_sim: simulated joint/level" color="#1f77b4"/>
       <curve name="/diagnostics/ebac_ros/ebac_controller/ebac_controller: E-BAC controller/level" color="#d62728"/>
       <curve name="/diagnostics/ebac_ros/dpm_monitor/dpm_monitor: dynamic poles/level" color="#1ac938"/>
      </plot>
     </DockArea>
     <DockArea name="Counters: fixed-gain fallbacks, stalls, missed commands, lost records">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <limitY/>
       <curve name="/diagnostics/ebac_ros/ebac_controller/ebac_controller: E-BAC controller/fixed_gain_fallbacks" color="#1f77b4"/>
       <curve name="/diagnostics/ebac_ros/joint_sim/joint_sim: simulated joint/stalls" color="#d62728"/>
       <curve name="/diagnostics/ebac_ros/joint_sim/joint_sim: simulated joint/missed_commands" color="#1ac938"/>
       <curve name="/diagnostics/ebac_ros/dpm_monitor/dpm_monitor: dynamic poles/lost_controller_records" color="#ff7f0e"/>
       <curve name="/diagnostics/ebac_ros/dpm_monitor/dpm_monitor: dynamic poles/margin_rad_s" color="#f14cc1"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Loop timing" containers="1">
   <Container>
    <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
     <DockSplitter orientation="|" count="2" sizes="0.500000;0.500000">
      <DockArea name="Cycle timing (s): state age, execution time, periodicity">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/ebac_controller/state/state_age_s/position" color="#1f77b4"/>
        <curve name="/ebac_controller/state/execution_time_s/position" color="#d62728"/>
        <curve name="/ebac_controller/state/periodicity_s/position" color="#1ac938"/>
       </plot>
      </DockArea>
      <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
       <DockArea name="Joint states dropped (a newer one was queued)">
        <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
         <limitY/>
         <curve name="/ebac_controller/state/dropped_states/position" color="#1f77b4"/>
        </plot>
       </DockArea>
       <DockArea name="Round trip joint_sim sees (ms): p50, p99, max so far">
        <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
         <limitY/>
         <curve name="/diagnostics/ebac_ros/joint_sim/joint_sim: simulated joint/round_trip_p50_ms" color="#1f77b4"/>
         <curve name="/diagnostics/ebac_ros/joint_sim/joint_sim: simulated joint/round_trip_p99_ms" color="#d62728"/>
         <curve name="/diagnostics/ebac_ros/joint_sim/joint_sim: simulated joint/round_trip_max_ms" color="#1ac938"/>
        </plot>
       </DockArea>
      </DockSplitter>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.500000;0.500000">
      <DockArea name="Sampled loop: measured delay against the delay margin (samples)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/dpm_monitor/dominant/delay_samples/position" color="#1f77b4"/>
        <curve name="/dpm_monitor/dominant/delay_margin_samples/position" color="#d62728"/>
        <curve name="/dpm_monitor/dominant/step_margin_samples/position" color="#2ca02c"/>
       </plot>
      </DockArea>
      <DockArea name="Sampled loop: spectral radius |z| max (1 = unstable)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <limitY/>
        <curve name="/dpm_monitor/dominant/sampled_radius/position" color="#1f77b4"/>
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <!-- The ROS 2 topic subscriber: every element is needed (an absent one reads as false or 0). -->
 <Plugins>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="false"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <boolean_strings_to_number value="true"/>
   <remove_suffix_from_strings value="true"/>
   <selected_topics value="/joint_states;/effort_controller/commands;/ebac_controller/state;/dpm_monitor/poles;/dpm_monitor/dominant;/diagnostics"/>
  </plugin>
 </Plugins>
 <customMathEquations/>
 <snippets/>
</root>
