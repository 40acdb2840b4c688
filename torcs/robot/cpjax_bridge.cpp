/*
 * cpjax_bridge: a TORCS 1.3.7 robot that hands the wheel to a Python process.
 *
 * Copyright (C) 2026 the cpjax authors.
 *
 * This program is free software; you can redistribute it and/or modify it under the terms of the
 * GNU General Public License as published by the Free Software Foundation; either version 2 of the
 * License, or (at your option) any later version.  See torcs/LICENSE.
 *
 * Every robot call (every 0.02 s of simulated time) the robot writes one sensor packet to a UNIX
 * socket and blocks until one command packet comes back, so the Python side steps TORCS
 * synchronously and deterministically.  The socket path comes from CPJAX_TORCS_SOCKET.  Packets
 * are little-endian float64 arrays of fixed length (SENSOR_LEN out, COMMAND_LEN in); the layouts
 * below are mirrored in cpjax/envs/torcs.py, which checks PROTOCOL_VERSION in the first packet.
 *
 * The robot can also drive by itself: a built-in speed controller (the idea of
 * cpjax/envs/driving.py: the target speed, or less before corners, which are taken at a fraction
 * `corner grip` of mu * g / R) and a simple steering autopilot, used for the warm-up before an
 * episode.  If the socket closes or stays silent for CPJAX_TORCS_TIMEOUT seconds, the robot ends
 * the TORCS process, so no orphan survives its Python driver.
 */

#include <errno.h>
#include <math.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <vector>

#include <car.h>
#include <raceman.h>
#include <robot.h>
#include <robottools.h>
#include <tgf.h>
#include <track.h>

namespace {

const int PROTOCOL_VERSION = 1;
const int NUM_RAYS = 19;
const double RAY_RANGE = 200.0;       // m
const double EDGE_STEP = 2.0;         // m between edge-polyline samples along the centreline
const double WINDOW_BACK = 40.0;      // m of edge behind the car the rays test ...
const double WINDOW_AHEAD = 260.0;    // ... and ahead of it
const double GRAVITY = 9.81;
const double PROFILE_BRAKE = 0.6;     // braking envelope, as a fraction of the corner grip
const double SHIFT = 0.9;             // upshift at this fraction of the red line
const double SHIFT_MARGIN = 4.0;      // m/s of hysteresis for downshifts

// Sensor packet (robot -> Python), float64 each.
enum Sensor {
  S_VERSION = 0,   // PROTOCOL_VERSION
  S_TIME,          // simulated time, s
  S_ANGLE,         // gym_torcs angle: track-axis direction minus car heading, rad, [-pi, pi]
  S_TRACKPOS,      // toMiddle / (width / 2): +1 on the left edge, -1 on the right edge
  S_SPEEDX,        // car-frame velocity, km/h (x forward, y left, z up)
  S_SPEEDY,
  S_SPEEDZ,
  S_TRACK,         // 19 range finders at -90, -80, ..., 90 deg (counter-clockwise > 0), m
  S_RPM = S_TRACK + NUM_RAYS,  // engine speed, rev/min
  S_WHEELSPIN,     // 4 wheel spin velocities, rad/s (FR, FL, RR, RL)
  S_X = S_WHEELSPIN + 4,  // world position, m
  S_Y,
  S_YAW,           // world heading, rad (counter-clockwise > 0)
  S_YAWRATE,       // rad/s
  S_DISTRACED,     // distance raced since the start, m
  S_DISTFROMSTART, // distance from the start line along the track, m
  S_DAMAGE,        // accumulated damage points
  S_GEAR,
  S_STEER,         // steering command applied at this call, [-1, 1] (+1 = full left)
  S_SPEEDCMD,      // the speed controller's target, m/s
  S_TRACKLEN,      // track length, m
  S_WIDTH,         // track width here, m
  SENSOR_LEN
};

// Command packet (Python -> robot), float64 each.
enum Command {
  C_STEER = 0,  // [-1, 1], +1 = full left (front-wheel angle = steer * steer lock)
  C_ACCEL,      // throttle [0, 1]   (MODE_MANUAL only)
  C_BRAKE,      // brake [0, 1]      (MODE_MANUAL only)
  C_MODE,       // one of Mode
  C_REPEAT,     // apply this command for this many robot calls before the next sensor packet
  COMMAND_LEN
};

enum Mode {
  MODE_QUIT = -1,    // end the TORCS process now
  MODE_MANUAL = 0,   // steer, throttle and brake as given
  MODE_SPEED = 1,    // steer as given, throttle / brake by the built-in speed controller
  MODE_AUTO = 2,     // the robot steers (autopilot) and holds the speed itself
};

struct Config {
  double target_speed;   // m/s on straights
  double corner_grip;    // fraction of mu g / R the corner speed uses
  double speed_gain;     // 1/s
  double max_accel;      // m/s^2 at full throttle (pedal scale)
  double max_brake;      // m/s^2 at full brake (pedal scale)
  double speed_preview;  // s of look-ahead
  double timeout;        // s of silence before the robot ends TORCS
};

struct Bridge {
  Config cfg;
  int fd = -1;
  tTrack *track = nullptr;
  // edge polylines, EDGE_STEP apart along the centreline; sample k starts at station[k]
  std::vector<double> left_x, left_y, right_x, right_y, station;
  std::vector<int> seg_first;        // first sample of each segment (by seg->id)
  std::vector<double> profile_v2;    // speed limit^2 on a 1 m grid, (m/s)^2
  double command[COMMAND_LEN] = {0.0, 0.0, 0.0, MODE_AUTO, 1.0};
  int repeat_left = 0;
  double last_steer = 0.0;
  double last_speed_cmd = 0.0;
};

Bridge bridge;

double env_number(const char *name, double fallback) {
  const char *value = getenv(name);
  return value ? atof(value) : fallback;
}

[[noreturn]] void die(const char *why) {
  fprintf(stderr, "cpjax_bridge: %s; ending TORCS\n", why);
  fflush(stderr);
  _exit(3);
}

// ---------------------------------------------------------------------------------------- socket
void connect_socket() {
  const char *path = getenv("CPJAX_TORCS_SOCKET");
  if (!path) die("CPJAX_TORCS_SOCKET is not set (start TORCS through cpjax.envs.torcs)");
  sockaddr_un addr;
  memset(&addr, 0, sizeof(addr));
  addr.sun_family = AF_UNIX;
  if (strlen(path) >= sizeof(addr.sun_path)) die("socket path too long");
  strcpy(addr.sun_path, path);
  bridge.fd = socket(AF_UNIX, SOCK_STREAM, 0);
  if (bridge.fd < 0 || connect(bridge.fd, (sockaddr *)&addr, sizeof(addr)) != 0) {
    die("cannot connect to the Python side");
  }
}

void write_all(const void *buf, size_t len) {
  const char *p = (const char *)buf;
  while (len > 0) {
    ssize_t n = send(bridge.fd, p, len, MSG_NOSIGNAL);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) die("the Python side closed the socket");
    p += n;
    len -= (size_t)n;
  }
}

void read_all(void *buf, size_t len) {
  char *p = (char *)buf;
  while (len > 0) {
    pollfd pfd = {bridge.fd, POLLIN, 0};
    int ready = poll(&pfd, 1, (int)(bridge.cfg.timeout * 1000.0));
    if (ready < 0 && errno == EINTR) continue;
    if (ready == 0) die("no command from the Python side within CPJAX_TORCS_TIMEOUT");
    ssize_t n = recv(bridge.fd, p, len, 0);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) die("the Python side closed the socket");
    p += n;
    len -= (size_t)n;
  }
}

// ------------------------------------------------------------------------------------ track data
double seg_width(tTrackSeg *seg, double to_start) { return RtTrackGetWidth(seg, to_start); }

// The segment's toStart unit per metre of centreline (1 on straights, 1/R rad on curves).
double to_start_per_metre(tTrackSeg *seg) {
  return seg->type == TR_STR ? 1.0 : 1.0 / seg->radius;
}

void build_edges(tTrack *track) {
  Bridge &b = bridge;
  b.seg_first.assign(track->nseg, 0);
  tTrackSeg *seg = track->seg->next;  // track->seg is the last segment; next is the first
  for (int i = 0; i < track->nseg; ++i, seg = seg->next) {
    int n = (int)ceil(seg->length / EDGE_STEP);
    if (n < 1) n = 1;
    b.seg_first[seg->id] = (int)b.station.size();
    for (int k = 0; k < n; ++k) {
      double metres = seg->length * k / n;
      tTrkLocPos p;
      memset(&p, 0, sizeof(p));
      p.seg = seg;
      p.toStart = (tdble)(metres * to_start_per_metre(seg));
      double half = 0.5 * seg_width(seg, p.toStart);
      tdble x, y;
      p.toMiddle = (tdble)half;
      RtTrackLocal2Global(&p, &x, &y, TR_TOMIDDLE);
      b.left_x.push_back(x);
      b.left_y.push_back(y);
      p.toMiddle = (tdble)-half;
      RtTrackLocal2Global(&p, &x, &y, TR_TOMIDDLE);
      b.right_x.push_back(x);
      b.right_y.push_back(y);
      b.station.push_back(seg->lgfromstart + metres);
    }
  }
}

// v^2 limit on a 1 m grid: grip * mu * g * R in corners, under a cyclic braking envelope.
void build_profile(tTrack *track) {
  Bridge &b = bridge;
  int n = (int)ceil(track->length);
  b.profile_v2.assign(n, 1e9);
  std::vector<double> decel(n, 0.0);
  tTrackSeg *seg = track->seg->next;
  for (int i = 0; i < track->nseg; ++i, seg = seg->next) {
    double mu = seg->surface->kFriction;
    double lim = seg->type == TR_STR ? 1e9 : b.cfg.corner_grip * mu * GRAVITY * seg->radius;
    int lo = (int)floor(seg->lgfromstart), hi = (int)ceil(seg->lgfromstart + seg->length);
    for (int k = lo; k <= hi; ++k) {
      int j = ((k % n) + n) % n;
      if (lim < b.profile_v2[j]) b.profile_v2[j] = lim;
      decel[j] = PROFILE_BRAKE * b.cfg.corner_grip * mu * GRAVITY;
    }
  }
  for (int pass = 0; pass < 2; ++pass) {  // twice round, so the envelope wraps past the line
    for (int i = n - 1; i >= 0; --i) {
      double next = b.profile_v2[(i + 1) % n] + 2.0 * decel[i];
      if (next < b.profile_v2[i]) b.profile_v2[i] = next;
    }
  }
}

// -------------------------------------------------------------------------------------- sensors
int sample_index(tCarElt *car) {
  tTrackSeg *seg = car->_trkPos.seg;
  double metres = car->_trkPos.toStart / to_start_per_metre(seg);
  int n = (int)ceil(seg->length / EDGE_STEP);
  if (n < 1) n = 1;
  int k = (int)floor(metres / seg->length * n);
  if (k < 0) k = 0;
  if (k > n - 1) k = n - 1;
  return bridge.seg_first[seg->id] + k;
}

// Distance along a ray from (px, py) in direction (ux, uy) to the segment a-b, or RAY_RANGE.
double ray_hit(double px, double py, double ux, double uy, double ax, double ay, double bx,
               double by) {
  double rx = ax - px, ry = ay - py, ex = bx - ax, ey = by - ay;
  double den = ux * ey - uy * ex;
  if (fabs(den) < 1e-9) return RAY_RANGE;
  double dist = (rx * ey - ry * ex) / den;
  double frac = (rx * uy - ry * ux) / den;
  if (dist < 0.0 || frac < 0.0 || frac > 1.0) return RAY_RANGE;
  return dist;
}

void range_finders(tCarElt *car, double *out) {
  Bridge &b = bridge;
  int total = (int)b.station.size();
  int centre = sample_index(car);
  int back = (int)(WINDOW_BACK / EDGE_STEP), ahead = (int)(WINDOW_AHEAD / EDGE_STEP);
  double px = car->_pos_X, py = car->_pos_Y;
  for (int r = 0; r < NUM_RAYS; ++r) {
    double theta = car->_yaw + (-90.0 + 10.0 * r) * M_PI / 180.0;
    double ux = cos(theta), uy = sin(theta), best = RAY_RANGE;
    for (int k = centre - back; k < centre + ahead; ++k) {
      int i = ((k % total) + total) % total, j = (i + 1) % total;
      double d = ray_hit(px, py, ux, uy, b.left_x[i], b.left_y[i], b.left_x[j], b.left_y[j]);
      if (d < best) best = d;
      d = ray_hit(px, py, ux, uy, b.right_x[i], b.right_y[i], b.right_x[j], b.right_y[j]);
      if (d < best) best = d;
    }
    out[r] = best;
  }
}

double track_angle(tCarElt *car) {
  double angle = RtTrackSideTgAngleL(&car->_trkPos) - car->_yaw;
  NORM_PI_PI(angle);
  return angle;
}

void fill_sensors(tCarElt *car, tSituation *s, double *out) {
  tTrackSeg *seg = car->_trkPos.seg;
  double width = seg_width(seg, car->_trkPos.toStart);
  memset(out, 0, sizeof(double) * SENSOR_LEN);
  out[S_VERSION] = PROTOCOL_VERSION;
  out[S_TIME] = s->currentTime;
  out[S_ANGLE] = track_angle(car);
  out[S_TRACKPOS] = car->_trkPos.toMiddle / (0.5 * width);
  out[S_SPEEDX] = car->_speed_x * 3.6;
  out[S_SPEEDY] = car->_speed_y * 3.6;
  out[S_SPEEDZ] = car->_speed_z * 3.6;
  range_finders(car, out + S_TRACK);
  out[S_RPM] = car->_enginerpm * 30.0 / M_PI;
  for (int i = 0; i < 4; ++i) out[S_WHEELSPIN + i] = car->_wheelSpinVel(i);
  out[S_X] = car->_pos_X;
  out[S_Y] = car->_pos_Y;
  out[S_YAW] = car->_yaw;
  out[S_YAWRATE] = car->_yaw_rate;
  out[S_DISTRACED] = car->_distRaced;
  out[S_DISTFROMSTART] = car->_distFromStartLine;
  out[S_DAMAGE] = car->_dammage;
  out[S_GEAR] = car->_gear;
  out[S_STEER] = bridge.last_steer;
  out[S_SPEEDCMD] = bridge.last_speed_cmd;
  out[S_TRACKLEN] = bridge.track->length;
  out[S_WIDTH] = width;
}

// ------------------------------------------------------------------------------------- driving
double speed_command(tCarElt *car) {
  Bridge &b = bridge;
  int n = (int)b.profile_v2.size();
  double ahead = car->_distFromStartLine + b.cfg.speed_preview * fmax(car->_speed_x, 0.0);
  int i = (((int)floor(ahead)) % n + n) % n;
  return fmin(b.cfg.target_speed, sqrt(b.profile_v2[i]));
}

void hold_speed(tCarElt *car) {
  Bridge &b = bridge;
  double cmd = speed_command(car);
  double accel = b.cfg.speed_gain * (cmd - car->_speed_x);
  b.last_speed_cmd = cmd;
  car->_accelCmd = (tdble)fmin(fmax(accel / b.cfg.max_accel, 0.0), 1.0);
  car->_brakeCmd = (tdble)fmin(fmax(-accel / b.cfg.max_brake, 0.0), 1.0);
}

int gear(tCarElt *car) {
  if (car->_gear <= 0) return 1;
  double wr = car->_wheelRadius(2);
  double up = car->_enginerpmRedLine / car->_gearRatio[car->_gear + car->_gearOffset];
  if (car->_gear < car->_gearNb - 1 - car->_gearOffset && up * wr * SHIFT < car->_speed_x) {
    return car->_gear + 1;
  }
  if (car->_gear > 1) {
    double down = car->_enginerpmRedLine / car->_gearRatio[car->_gear + car->_gearOffset - 1];
    if (down * wr * SHIFT > car->_speed_x + SHIFT_MARGIN) return car->_gear - 1;
  }
  return car->_gear;
}

// Aim along the track axis, pulled back toward the middle (the TORCS tutorial robot).
double autopilot_steer(tCarElt *car) {
  tTrackSeg *seg = car->_trkPos.seg;
  double angle = track_angle(car) - car->_trkPos.toMiddle / seg_width(seg, car->_trkPos.toStart);
  return angle / car->_steerLock;
}

void apply(tCarElt *car) {
  Bridge &b = bridge;
  int mode = (int)b.command[C_MODE];
  double steer = mode == MODE_AUTO ? autopilot_steer(car) : b.command[C_STEER];
  steer = fmin(fmax(steer, -1.0), 1.0);
  car->_steerCmd = (tdble)steer;
  b.last_steer = steer;
  if (mode == MODE_MANUAL) {
    car->_accelCmd = (tdble)fmin(fmax(b.command[C_ACCEL], 0.0), 1.0);
    car->_brakeCmd = (tdble)fmin(fmax(b.command[C_BRAKE], 0.0), 1.0);
    b.last_speed_cmd = 0.0;
  } else {
    hold_speed(car);
  }
  car->_gearCmd = gear(car);
  car->_clutchCmd = 0.0;
}

// ---------------------------------------------------------------------------- robot interface
void init_track(int, tTrack *track, void *, void **car_parm_handle, tSituation *) {
  bridge.track = track;
  *car_parm_handle = NULL;  // the car's default setup
}

void new_race(int, tCarElt *, tSituation *) {
  Bridge &b = bridge;
  b.cfg.target_speed = env_number("CPJAX_TORCS_TARGET_SPEED", 36.0);
  b.cfg.corner_grip = env_number("CPJAX_TORCS_CORNER_GRIP", 0.7);
  b.cfg.speed_gain = env_number("CPJAX_TORCS_SPEED_GAIN", 3.0);
  b.cfg.max_accel = env_number("CPJAX_TORCS_MAX_ACCEL", 4.0);
  b.cfg.max_brake = env_number("CPJAX_TORCS_MAX_BRAKE", 8.0);
  b.cfg.speed_preview = env_number("CPJAX_TORCS_SPEED_PREVIEW", 0.5);
  b.cfg.timeout = env_number("CPJAX_TORCS_TIMEOUT", 30.0);
  build_edges(b.track);
  build_profile(b.track);
  connect_socket();
}

void drive(int, tCarElt *car, tSituation *s) {
  Bridge &b = bridge;
  if (b.repeat_left <= 0) {
    double sensors[SENSOR_LEN];
    fill_sensors(car, s, sensors);
    write_all(sensors, sizeof(sensors));
    read_all(b.command, sizeof(b.command));
    if ((int)b.command[C_MODE] == MODE_QUIT) _exit(0);
    b.repeat_left = b.command[C_REPEAT] >= 1.0 ? (int)b.command[C_REPEAT] : 1;
  }
  apply(car);
  --b.repeat_left;
}

int pit_command(int, tCarElt *, tSituation *) { return ROB_PIT_IM; }

void end_race(int, tCarElt *, tSituation *) {}

void shutdown(int) {
  if (bridge.fd >= 0) close(bridge.fd);
  bridge.fd = -1;
}

int init_funct(int index, void *pt) {
  tRobotItf *itf = (tRobotItf *)pt;
  itf->rbNewTrack = init_track;
  itf->rbNewRace = new_race;
  itf->rbDrive = drive;
  itf->rbPitCmd = pit_command;
  itf->rbEndRace = end_race;
  itf->rbShutdown = shutdown;
  itf->index = index;
  return 0;
}

}  // namespace

// Module entry point: one robot, index 0.
extern "C" int cpjax_bridge(tModInfo *modInfo) {
  memset(modInfo, 0, 10 * sizeof(tModInfo));
  modInfo->name = strdup("cpjax_bridge");
  modInfo->desc = strdup("cpjax: steered over a UNIX socket by cpjax.envs.torcs");
  modInfo->fctInit = init_funct;
  modInfo->gfId = ROB_IDENT;
  modInfo->index = 0;
  return 0;
}
